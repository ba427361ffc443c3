"""Tables that fit: a cut cell shows its whole text on hover, and column widths are remembered."""

from __future__ import annotations

import pytest

pytest.importorskip("PySide6")
from PySide6.QtCore import QEvent, QSettings  # noqa: E402
from PySide6.QtGui import QHelpEvent  # noqa: E402
from PySide6.QtWidgets import QApplication, QTableWidget, QTableWidgetItem, QToolTip, QVBoxLayout, QWidget  # noqa: E402

from app.gui.widgets.tables import fit_tables  # noqa: E402


def _hover(table: QTableWidget, row: int, col: int) -> str:
    """Send a tooltip event over a cell; the tooltip text shown."""
    QToolTip.hideText()
    rect = table.visualRect(table.model().index(row, col))
    pos = rect.center()
    ev = QHelpEvent(QEvent.Type.ToolTip, pos, table.viewport().mapToGlobal(pos))
    QApplication.sendEvent(table.viewport(), ev)
    return QToolTip.text() if QToolTip.isVisible() else ""


def test_cut_cells_show_their_full_text_and_widths_persist(qtbot, tmp_path):
    settings = QSettings(str(tmp_path / "s.ini"), QSettings.Format.IniFormat)
    root = QWidget()
    qtbot.addWidget(root)
    table = QTableWidget(1, 2)
    QVBoxLayout(root).addWidget(table)
    long = "think she said the words twice over"
    table.setItem(0, 0, QTableWidgetItem(long))
    table.setItem(0, 1, QTableWidgetItem("ok"))
    assert fit_tables(root, settings, "T") == 1
    root.resize(400, 200)
    root.show()
    table.setColumnWidth(0, 60)
    qtbot.waitExposed(root)
    assert _hover(table, 0, 1) == ""                       # fits: no tooltip
    assert _hover(table, 0, 0) == long                     # cut: the whole text on hover
    table.setColumnWidth(0, 137)
    again = QTableWidget(1, 2)
    other = QWidget()
    qtbot.addWidget(other)
    QVBoxLayout(other).addWidget(again)
    fit_tables(other, settings, "T")
    assert again.columnWidth(0) == 137                     # the width the user chose comes back
