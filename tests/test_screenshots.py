"""Screenshot review: every panel, empty and filled, at 1400 x 900 and 1024 x 700, into docs/screenshots/.

Beside writing the pictures (committed, shown in the README and docs), it reads every visible label and
table cell: text that does not fit its widget must carry a tooltip with the whole text, and every empty
panel must say what is missing (a hint, not a blank plot).
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("PySide6")
from PySide6.QtWidgets import QAbstractItemView, QApplication, QLabel, QTableWidget  # noqa: E402

from app.gui.widgets.tables import shows_full_text  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "screenshots"
SIZES = ((1400, 900), (1024, 700))


def _slug(text: str) -> str:
    return text.lower().replace(" ", "-")


def _clipped_without_tooltip(page) -> list[str]:
    """Visible labels and table cells whose text is wider than their room and that have no tooltip."""
    bad = []
    for lab in page.findChildren(QLabel):
        if not lab.isVisible() or lab.wordWrap() or not lab.text() or lab.textFormat() == 1 or "<" in lab.text():
            continue
        if lab.fontMetrics().horizontalAdvance(lab.text()) > lab.contentsRect().width() + 1 and not lab.toolTip():
            bad.append(f"label {lab.text()!r}")
    for table in page.findChildren(QTableWidget):
        if not table.isVisible() or shows_full_text(table):
            continue
        fm = table.fontMetrics()
        for r in range(min(table.rowCount(), 40)):
            for c in range(table.columnCount()):
                item = table.item(r, c)
                if item is None or not item.text() or table.isColumnHidden(c):
                    continue
                room = table.columnWidth(c) - 8
                if fm.horizontalAdvance(item.text()) > room and not item.toolTip():
                    bad.append(f"{type(page).__name__} table cell {item.text()!r}")
    return bad


def _shoot(window, qtbot, state: str) -> list[str]:
    """Save every tab at both sizes; the clipped texts found on the way."""
    OUT.mkdir(parents=True, exist_ok=True)
    problems = []
    for w, h in SIZES:
        window.resize(w, h)
        for i in range(window.tabs.count()):
            window.tabs.setCurrentIndex(i)
            getattr(window.tabs.widget(i), "wait_thumbnails", lambda: None)()   # pictures decoded off-thread
            for _ in range(3):
                QApplication.processEvents()
            name = window.tabs.tabText(i)
            assert window.grab().save(str(OUT / f"{_slug(name)}-{state}-{w}x{h}.png"))
            problems += [f"{name} {w}x{h}: {p}" for p in _clipped_without_tooltip(window.tabs.widget(i))]
    return problems



def test_empty_panels_say_what_is_missing(window, qtbot):
    problems = _shoot(window, qtbot, "empty")
    assert not problems, problems
    for i in range(window.tabs.count()):
        window.tabs.setCurrentIndex(i)
        QApplication.processEvents()
        page = window.tabs.widget(i)
        texts = " ".join(lab.text() for lab in page.findChildren(QLabel) if lab.isVisible()).lower()
        assert any(w in texts for w in ("open", "project", "run", "no ")), window.tabs.tabText(i)


def test_filled_panels_fit_their_text(window, qtbot, tracked_tiny_demo):
    assert window.open_project(tracked_tiny_demo.root)
    qtbot.waitUntil(lambda: window.current_take is not None, timeout=10000)
    problems = _shoot(window, qtbot, "filled")
    assert not problems, problems
    assert isinstance(window.pipeline.table, QAbstractItemView)
