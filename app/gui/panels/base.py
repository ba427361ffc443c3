"""Base class of every panel: gets the main window (project, job runner, errors) and project changes."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from PySide6.QtCore import Qt
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import QCheckBox, QFrame, QLabel, QMessageBox, QPushButton, QVBoxLayout, QWidget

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
    LAZY = True  # load a project when first shown (main_window.load_panel), not when it opens
    HELP = ""   # rich text for F1: what each plot shows, in which units, and what every colour and mark means

    def __init__(self, window: MainWindow) -> None:
        super().__init__(window)
        self.window_ = window

    # -- F1 help ------------------------------------------------------------------------------------
    def help_keys(self) -> list[tuple[str, str]]:
        """(key, what it does) listed in the F1 help: the panel's live key bindings and buttons' shortcuts."""
        from PySide6.QtWidgets import QAbstractButton

        buttons = [(b.shortcut().toString(), b.toolTip() or b.text().replace("&", ""))
                   for b in self.findChildren(QAbstractButton) if not b.shortcut().isEmpty()]
        return buttons + [(k, w) for k, w in self.shortcut_rows() if k]

    def help_html(self) -> str:
        """The F1 text: the panel's plots, colours and marks, then its keys."""
        rows = "".join(f"<tr><td><b>{k}</b>&nbsp;&nbsp;</td><td>{w}</td></tr>" for k, w in self.help_keys())
        return f"<h3>{self.title}</h3>{self.HELP}<h4>Keys</h4><table>{rows}</table>"

    def show_help(self) -> QMessageBox:
        """This panel's help (F1): what its plots and colours mean, and its keys."""
        box = QMessageBox(QMessageBox.Icon.Information, f"{self.title} help", self.help_html(),
                          QMessageBox.StandardButton.Ok, self)
        box.setObjectName("panelHelp")
        box.setTextFormat(Qt.TextFormat.RichText)
        box.open()
        self.help_box = box
        return box

    def bind_help(self) -> None:
        """Bind F1 to show_help unless the panel bound it itself (called once by the main window)."""
        if not any(k == "F1" for k, _ in self.shortcut_rows()):
            self.add_shortcuts({"F1": self.show_help}, {"F1": "this panel's help: its plots, colours and keys"})

    def set_project(self, project: Project | None) -> None:
        """Called whenever a project is opened or closed."""

    # -- the empty state -----------------------------------------------------------------------------
    def show_empty(self, text: str, button: str | None = None, action: Callable[[], object] | None = None) -> None:
        """Cover the panel with a hint saying what is missing and, when given, a button that produces it."""
        if getattr(self, "_empty", None) is None:
            self._empty = QFrame(self)
            self._empty.setObjectName("emptyState")
            self._empty.setAutoFillBackground(True)
            lay = QVBoxLayout(self._empty)
            lay.addStretch(1)
            self._empty_label = QLabel("")
            self._empty_label.setWordWrap(True)
            self._empty_label.setAlignment(Qt.AlignmentFlag.AlignCenter)
            self._empty_button = QPushButton("")
            lay.addWidget(self._empty_label)
            lay.addWidget(self._empty_button, 0, Qt.AlignmentFlag.AlignHCenter)
            lay.addStretch(2)
            self._empty_action: Callable[[], object] | None = None
            self._empty_button.clicked.connect(lambda: self._empty_action() if self._empty_action else None)
        self._empty_label.setText(text)
        self._empty_button.setText(button or "")
        self._empty_button.setVisible(bool(button))
        self._empty_action = action
        self._empty.setGeometry(self.rect())
        self._empty.raise_()
        self._empty.show()

    def hide_empty(self) -> None:
        """Remove the empty-state cover (the panel has something to show)."""
        if getattr(self, "_empty", None) is not None:
            self._empty.hide()

    @property
    def empty_hint(self) -> str:
        """The empty-state text shown now ('' when the panel shows its content)."""
        e = getattr(self, "_empty", None)
        return self._empty_label.text() if e is not None and not e.isHidden() else ""

    def resizeEvent(self, event) -> None:  # noqa: N802 - Qt override
        """Keep the empty-state cover over the whole panel."""
        super().resizeEvent(event)
        if getattr(self, "_empty", None) is not None:
            self._empty.setGeometry(self.rect())

    # -- the shared frame cursor ------------------------------------------------------------------
    def frame_lock(self) -> QCheckBox:
        """A 'lock frame' toggle: while checked this panel keeps its own frame (made once, placed by the panel)."""
        if getattr(self, "_frame_lock", None) is None:
            self._frame_lock = QCheckBox("lock frame")
            self._frame_lock.setToolTip("keep this panel's own frame instead of following the shared cursor")
        return self._frame_lock

    @property
    def frame_locked(self) -> bool:
        """Whether this panel keeps its own frame."""
        lock = getattr(self, "_frame_lock", None)
        return bool(lock is not None and lock.isChecked())

    def follow_frames(self, show: Callable[[int], object]) -> None:
        """Call `show(frame)` whenever the shared frame cursor moves, unless this panel is locked."""
        self.window_.frame_changed.connect(lambda f: None if self.frame_locked else show(int(f)))
        self._followers = [*getattr(self, "_followers", []), show]

    def follow_now(self) -> None:
        """Show the shared frame cursor's frame now (a panel loaded after the cursor moved)."""
        for show in getattr(self, "_followers", []):
            if not self.frame_locked:
                show(int(self.window_.frame))

    def publish_frame(self, frame: int) -> None:
        """Move the shared frame cursor to `frame` (a no-op while this panel is locked)."""
        if not self.frame_locked:
            self.window_.set_frame(int(frame))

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
