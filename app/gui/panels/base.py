"""Base class of every panel: gets the main window (project, job runner, errors) and project changes."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from PySide6.QtCore import Qt
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

if TYPE_CHECKING:
    from app.gui.main_window import MainWindow
    from capture.project import Project


class PanelBase(QWidget):
    """A panel of the main window.

    `self.window_` is the MainWindow: `.project` (capture.project.Project or None),
    `.run_job(fn, *args, title=..., on_done=callable)` runs `fn(ctx, *args)` off the GUI thread with
    progress + cancel, `.show_error(exc_or_text)` shows a dialog saying what to do, `.status(text)`
    writes the status bar, `.undo_stack` is the shared QUndoStack, and the signals
    `project_changed(object)`, `take_changed(str)`, `frame_changed(int)` keep panels in step.
    """

    title = ""

    def __init__(self, window: MainWindow) -> None:
        super().__init__(window)
        self.window_ = window

    def set_project(self, project: Project | None) -> None:
        """Called whenever a project is opened or closed."""

    def add_shortcuts(self, keys: dict[str, Callable[[], object]],
                      descriptions: dict[str, str] | None = None) -> list[QShortcut]:
        """Keyboard shortcuts active while the focus is inside this panel (so panels never clash).

        Each binding is described (for the Help menu's shortcut sheet) by `descriptions[key]`, else by the
        first line of its function's docstring.
        """
        made = []
        for key, fn in keys.items():
            sc = QShortcut(QKeySequence(key), self)
            sc.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
            sc.activated.connect(fn)
            sc.setWhatsThis((descriptions or {}).get(key) or _first_line(fn))
            made.append(sc)
        self._shortcut_objects = getattr(self, "_shortcut_objects", []) + made
        return made

    def shortcut_rows(self) -> list[tuple[str, str]]:
        """(key, what it does) of every shortcut this panel bound, as Qt reads the key."""
        return [(sc.key().toString(), sc.whatsThis()) for sc in getattr(self, "_shortcut_objects", [])]


def _first_line(fn: Callable[[], object]) -> str:
    """The first docstring line of a bound function ('' for lambdas and undocumented ones)."""
    doc = getattr(fn, "__doc__", None) or ""
    return "" if getattr(fn, "__name__", "") == "<lambda>" else doc.strip().splitlines()[0] if doc.strip() else ""


class PlaceholderPanel(PanelBase):
    """Shown for a stage whose panel is not written yet."""

    def __init__(self, window: MainWindow, title: str) -> None:
        super().__init__(window)
        self.title = title
        lay = QVBoxLayout(self)
        self.label = QLabel(f"{title}: run this stage from the command line (`headpose --help`).")
        lay.addWidget(self.label)
        lay.addStretch(1)
