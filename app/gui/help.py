"""Help: the keyboard-shortcut sheet read from the live key bindings, and the About text with versions."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

from PySide6.QtWidgets import QDialog, QDialogButtonBox, QHeaderView, QTableWidget, QTableWidgetItem, QVBoxLayout

if TYPE_CHECKING:
    from app.gui.main_window import MainWindow


def shortcut_rows(window: MainWindow) -> list[tuple[str, str, str]]:
    """(where, key, what it does) for every menu action with a shortcut and every panel key binding."""
    rows: list[tuple[str, str, str]] = []
    for menu_action in window.menuBar().actions():
        menu = menu_action.menu()
        if menu is None:
            continue
        for act in menu.actions():
            if not act.shortcut().isEmpty():
                rows.append(("menu " + menu_action.text().replace("&", ""), act.shortcut().toString(),
                             act.text().replace("&", "").rstrip("…")))
    rows += [("Viewer", key, what) for key, what in window.viewer.KEYS]
    for title, panel in window.panels.items():
        rows += [(title, key, what or "see the panel's F1 help") for key, what in panel.shortcut_rows()]
    return rows


class ShortcutSheet(QDialog):
    """A table of every keyboard shortcut of the window and its panels."""

    def __init__(self, window: MainWindow) -> None:
        super().__init__(window)
        self.setWindowTitle("Keyboard shortcuts")
        rows = shortcut_rows(window)
        self.table = QTableWidget(len(rows), 3)
        self.table.setHorizontalHeaderLabels(["Where", "Key", "Does"])
        self.table.verticalHeader().setVisible(False)
        for i, row in enumerate(rows):
            for j, text in enumerate(row):
                item = QTableWidgetItem(text)
                item.setToolTip(text)
                self.table.setItem(i, j, item)
        self.table.horizontalHeader().setSectionResizeMode(2, QHeaderView.ResizeMode.Stretch)
        self.table.resizeColumnsToContents()
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(self.reject)
        lay = QVBoxLayout(self)
        lay.addWidget(self.table)
        lay.addWidget(buttons)
        self.resize(620, 560)


def _version(name: str) -> str:
    """An installed distribution's version ('not installed' when absent)."""
    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


def about_text() -> str:
    """What the workstation is and the versions it runs on (rich text)."""
    import sys

    libs = ("headpose-workstation", "PySide6", "pyqtgraph", "numpy", "scipy", "h5py",
            "opencv-contrib-python-headless", "torch", "av")
    items = "".join(f"<tr><td>{n}</td><td>{_version(n)}</td></tr>" for n in libs)
    return ("<b>Head-pose workstation</b><p>Multi-view talking-face footage to models that predict head pose "
            "from speech: calibration, AAM tracking with manual correction, triangulation, Procrustes pose, "
            "speech features, corpus, BLSTM and CVAE training, review.</p>"
            f"<table>{items}<tr><td>Python</td><td>{sys.version.split()[0]}</td></tr></table>")
