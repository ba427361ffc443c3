"""The main window: project browser, frame viewer, the six stage panels, job runner, menus, settings."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtGui import QAction, QCloseEvent, QKeySequence, QUndoStack
from PySide6.QtWidgets import QDockWidget, QFileDialog, QMainWindow, QMessageBox, QTabWidget

from app.gui.errors import show_error
from app.gui.job_runner import JobRunner
from app.gui.panels import PANELS, make_panel
from app.gui.widgets.frame_viewer import FrameViewer
from app.gui.widgets.project_browser import ProjectBrowser
from capture.project import Project

MAX_RECENT = 8


class Panels(dict):
    """The panels by title. A panel not shown since the project opened loads the project when it is first
    shown or asked for by title (`window.panels[title]`); iterating over them loads nothing."""

    def __init__(self, window: MainWindow) -> None:
        super().__init__()
        self.window = window

    def __getitem__(self, title: str) -> Any:
        panel = super().__getitem__(title)
        self.window.load_panel(panel)
        return panel


class MainWindow(QMainWindow):
    """Top-level window; panels reach the project, jobs, errors and undo through it."""

    project_changed = Signal(object)
    take_changed = Signal(str)
    frame_changed = Signal(int)

    def __init__(self) -> None:
        super().__init__()
        self.setWindowTitle("Head-pose workstation")
        self.project: Project | None = None
        self.current_take: str | None = None
        self.frame = 0                  # the shared frame cursor, on the current take's clock
        self.settings = QSettings("headpose", "workstation")
        self.undo_stack = QUndoStack(self)
        self.last_error = None
        self.persist_layout = True      # False for screenshots: they must not change the next launch
        self._build()
        self._restore()

    # -- construction ---------------------------------------------------------------------------
    def _build(self) -> None:
        self.browser = ProjectBrowser()
        self.browser.take_selected.connect(self.select_take)
        dock = QDockWidget("Project", self)
        dock.setObjectName("projectDock")
        dock.setWidget(self.browser)
        self.addDockWidget(Qt.DockWidgetArea.LeftDockWidgetArea, dock)
        self.project_dock = dock
        self.jobs = JobRunner()
        self.tabs = QTabWidget()
        self.panels = Panels(self)
        self._pending: set[Any] = set()   # panels that have not loaded the open project yet (lazy: not shown)
        self._showing: dict[int, Any] = {}  # id(panel) -> the project it was last given
        self.tabs.currentChanged.connect(lambda i: self.load_panel(self.tabs.widget(i)))
        self.pipeline = make_panel("pipeline", "Pipeline", self)
        self.panels["Pipeline"] = self.pipeline
        self.tabs.addTab(self.pipeline, "Pipeline")
        self.viewer = FrameViewer()
        self.viewer.frame_changed.connect(self.set_frame)
        self.frame_changed.connect(self._viewer_follows)
        self.tabs.addTab(self.viewer, "Viewer")
        for module, title in PANELS:
            panel = make_panel(module, title, self)
            self.panels[title] = panel
            self.tabs.addTab(panel, title)
        self.setCentralWidget(self.tabs)
        self.jobs.job_failed.connect(lambda title, e: self.show_error(e))
        self.jobs.job_finished.connect(lambda title, r: self.update_empty_states())
        self.jobs.job_finished.connect(lambda title, r: self.status(f"{title} finished"))
        self.statusBar().addPermanentWidget(self.jobs)
        self._menus()
        from app.gui.widgets.tables import fit_tables

        for title, panel in self.panels.items():
            fit_tables(panel, self.settings, title)
            panel.bind_help()
        self.update_empty_states()
        self.status("Open a project (Ctrl+O) or create the demo with `headpose demo`.")

    def _menus(self) -> None:
        file_menu = self.menuBar().addMenu("&File")
        self._action(file_menu, "&New project…", self.new_project_dialog, QKeySequence.StandardKey.New)
        self._action(file_menu, "&Open project…", self.open_project_dialog, QKeySequence.StandardKey.Open)
        self.recent_menu = file_menu.addMenu("Open &recent")
        self._action(file_menu, "&Import take…", self.import_dialog, "Ctrl+I")
        self._action(file_menu, "&Close project", lambda: self.set_project(None), QKeySequence.StandardKey.Close)
        file_menu.addSeparator()
        self._action(file_menu, "&Quit", self.close, QKeySequence.StandardKey.Quit)
        edit = self.menuBar().addMenu("&Edit")
        undo = self.undo_stack.createUndoAction(self, "&Undo")
        undo.setShortcut(QKeySequence.StandardKey.Undo)
        redo = self.undo_stack.createRedoAction(self, "&Redo")
        redo.setShortcut(QKeySequence.StandardKey.Redo)
        edit.addActions([undo, redo])
        view = self.menuBar().addMenu("&View")
        for i in range(self.tabs.count()):
            name = self.tabs.tabText(i)
            self._action(view, name, lambda i=i: self.tabs.setCurrentIndex(i), f"Ctrl+{i}" if i < 10 else None)
        view.addSeparator()
        toggle = self.project_dock.toggleViewAction()
        toggle.setText("Project &browser")
        toggle.setShortcut(QKeySequence("Ctrl+B"))
        view.addAction(toggle)
        jobs = self.menuBar().addMenu("&Jobs")
        from app.jobs.stage import STAGES

        for stage in STAGES:
            self._action(jobs, f"Run {stage.title.lower()}", lambda s=stage.name: self.run_stage(s))
        jobs.addSeparator()
        self._action(jobs, "Cancel running job", self.jobs.cancel, "Esc")
        help_menu = self.menuBar().addMenu("&Help")
        self._action(help_menu, "&Keyboard shortcuts", self.show_shortcuts, "Ctrl+/")
        self._action(help_menu, "&Documentation", self.show_docs)
        self._action(help_menu, "&About", self.show_about)
        self._refresh_recent()

    def run_stage(self, name: str) -> bool:
        """Run a pipeline stage (menu or Pipeline page) as a background job."""
        if self.project is None:
            self.show_error("Open or create a project first.")
            return False
        self.tabs.setCurrentWidget(self.pipeline)
        return self.pipeline.run_stage(name)

    def show_shortcuts(self):
        """The shortcut sheet of every menu action and panel key binding."""
        from app.gui.help import ShortcutSheet

        sheet = ShortcutSheet(self)
        sheet.open()
        return sheet

    def show_docs(self) -> None:
        """Open the docs folder (README and docs/*.md) in the system's viewer."""
        from PySide6.QtCore import QUrl
        from PySide6.QtGui import QDesktopServices

        docs = Path(__file__).resolve().parents[2] / "docs"
        QDesktopServices.openUrl(QUrl.fromLocalFile(str(docs)))
        self.status(f"Documentation: {docs}")

    def show_about(self):
        """About: what this is, and the versions of the software it runs on."""
        from app.gui.help import about_text

        box = QMessageBox(self)
        box.setWindowTitle("About the head-pose workstation")
        box.setText(about_text())
        box.open()
        return box

    def _action(self, menu, text: str, fn: Callable[[], Any], shortcut=None) -> QAction:
        act = QAction(text, self)
        if shortcut is not None:
            act.setShortcut(QKeySequence(shortcut))
        act.triggered.connect(fn)
        menu.addAction(act)
        return act

    # -- project --------------------------------------------------------------------------------
    def open_project(self, path: str | Path) -> bool:
        """Open a project folder; shows an error dialog and keeps the current one on failure."""
        try:
            project = Project.open(path)
        except Exception as e:  # noqa: BLE001 - every failure becomes a dialog saying what to do
            self.show_error(e)
            return False
        self.set_project(project)
        self._remember_recent(str(project.root.resolve()))
        return True

    def set_project(self, project: Project | None) -> None:
        """Make `project` current and tell every panel."""
        if self.project is not None:
            self.project.close()
        self.project = None
        current = self.tabs.currentWidget()
        self._pending.clear()
        for panel in self.panels.values():  # panels not shown load the project when first shown (lazy)
            if project is not None and getattr(panel, "LAZY", False) and panel is not current:
                if self._showing.get(id(panel)) is not None:
                    self._give(panel, None)  # drop the previous project's data, as on close
                self._pending.add(panel)
        self.project = project
        self.current_take = None
        self.frame = 0
        self.undo_stack.clear()
        self.viewer.set_project(project)
        self.browser.set_project(project)
        for panel in self.panels.values():
            if panel not in self._pending:
                self._give(panel, project)
        self.setWindowTitle(f"Head-pose workstation — {project.name}" if project else "Head-pose workstation")
        self.update_empty_states()
        self.project_changed.emit(project)
        if project is not None:
            self.status(f"Opened {project.root}")
            last = self.settings.value(f"last_take/{project.root.resolve()}")
            names = self.browser.take_names()
            if names:
                self.browser.select_take(last if last in names else names[0])

    def _give(self, panel: Any, project: Project | None) -> None:
        """Tell one panel about the project (a panel failing must not stop the others)."""
        self._showing[id(panel)] = project
        try:
            panel.set_project(project)
        except Exception as e:  # noqa: BLE001 - shown as a dialog saying what to do
            self.show_error(e)

    def load_panel(self, panel: Any) -> None:
        """Load the open project into a panel that has not shown it yet (on its first show), then bring it to
        the shared take and frame cursor."""
        if panel not in self._pending or self.project is None:
            return
        self._pending.discard(panel)
        self._give(panel, self.project)
        if self.frame:
            getattr(panel, "follow_now", lambda: None)()

    def select_take(self, name: str) -> None:
        """Show a take in the viewer and tell the panels."""
        if self.project is None or name == self.current_take:
            return
        try:
            self.viewer.set_take(name)
        except Exception as e:  # noqa: BLE001
            self.show_error(e)
            return
        self.current_take = name
        self.settings.setValue(f"last_take/{self.project.root.resolve()}", name)
        self.take_changed.emit(name)

    def update_empty_states(self) -> None:
        """Cover each panel that has nothing to show with what is missing and the action that produces it."""
        from app.jobs.stage import statuses
        from app.jobs.train import runs

        if self.project is None:
            for title, panel in self.panels.items():
                if title != "Pipeline":
                    panel.show_empty("No project is open. Open one (Ctrl+O) or create one (Ctrl+N); the "
                                     "Pipeline page lists recent projects and the demo.", "Open project…",
                                     self.open_project_dialog)
            return
        try:
            st = {k: v.state for k, v in statuses(self.project).items()}
        except Exception:  # noqa: BLE001 - a store that cannot be read is reported when a panel reads it
            st = {}
        needs = {
            "Calibration": ("calibrate", "No calibration yet: run it on the project's chequerboard footage.",
                            "Run calibration"),
            "Reconstruction": ("reconstruct", "No reconstruction yet: it needs the rig calibrated and the "
                               "streams tracked.", "Run reconstruction"),
            "Training": ("corpus", "No corpus to train on yet: export one from the Corpus panel.", "Export corpus"),
            "Review": ("train", "No trained run to review yet: train one in the Training panel.", "Train"),
        }
        trained_elsewhere = bool(runs(self.project))  # a run trained by `headpose train` on the corpus file
        for title, panel in self.panels.items():
            stage, text, button = needs.get(title, (None, "", ""))
            if stage is not None and st.get(stage) == "not run" and not (stage == "train" and trained_elsewhere):
                panel.show_empty(text, button, lambda s=stage: self.run_stage(s))
            else:
                panel.hide_empty()

    def set_frame(self, frame: int) -> None:
        """Move the shared frame cursor (take clock); every panel that is not locked follows."""
        frame = int(frame)
        if frame != self.frame:
            self.frame = frame
            self.frame_changed.emit(frame)

    def _viewer_follows(self, frame: int) -> None:
        if not self.viewer.lock.isChecked() and frame != self.viewer.frame_index:
            self.viewer.show_frame(frame)

    def new_project_dialog(self) -> None:
        """Ask for an empty folder and create a project with the thesis rig there."""
        folder = QFileDialog.getExistingDirectory(self, "New project folder")
        if not folder:
            return
        from capture.rig import dyadic_rig

        try:
            self.set_project(Project.create(folder, dyadic_rig()))
        except Exception as e:  # noqa: BLE001
            self.show_error(e)

    def import_dialog(self):
        """The new-take wizard (files -> cameras and subjects -> import job)."""
        if self.project is None:
            self.show_error("Open or create a project first.")
            return None
        from app.gui.import_wizard import ImportWizard

        wizard = ImportWizard(self)
        wizard.open()
        return wizard

    def open_project_dialog(self) -> None:
        """Ask for a project folder and open it."""
        folder = QFileDialog.getExistingDirectory(self, "Open project folder")
        if folder:
            self.open_project(folder)

    def _remember_recent(self, path: str) -> None:
        recent = [p for p in self.recent_projects() if p != path]
        self.settings.setValue("recent_projects", [path] + recent[: MAX_RECENT - 1])
        self._refresh_recent()

    def recent_projects(self) -> list[str]:
        """Recently opened project folders, newest first."""
        value = self.settings.value("recent_projects", [])
        return [value] if isinstance(value, str) else list(value or [])

    def _refresh_recent(self) -> None:
        self.recent_menu.clear()
        for p in self.recent_projects():
            act = QAction(p, self)
            act.triggered.connect(lambda _=False, p=p: self.open_project(p))
            self.recent_menu.addAction(act)

    # -- services for panels --------------------------------------------------------------------
    def run_job(self, fn: Callable[..., Any], *args: Any, title: str = "job",
                on_done: Callable[[Any], None] | None = None, **kwargs: Any) -> bool:
        """Run `fn(ctx, *args)` off the GUI thread with progress + cancel in the status bar."""
        started = self.jobs.start(fn, *args, title=title, on_done=on_done, **kwargs)
        if not started:
            self.status("Another job is running; cancel it first (Esc).")
        return started

    def start_stage(self, command: Any, on_done: Callable[[Any], None] | None = None) -> bool:
        """Start a RunStageCommand (app/gui/commands.py) on the open project, off the GUI thread."""
        if self.project is None:
            self.status("Open a project first.")
            return False
        started = command.execute(self.jobs, self.project, on_done=on_done)
        if not started:
            self.status("Another job is running; cancel it first (Esc).")
        return started

    def show_error(self, error: BaseException | str) -> None:
        """An error dialog that says what to do."""
        self.last_error = show_error(self, error)

    def status(self, text: str, ms: int = 8000) -> None:
        """A status-bar message."""
        self.statusBar().showMessage(text, ms)

    # -- settings -------------------------------------------------------------------------------
    def _restore(self) -> None:
        geo = self.settings.value("geometry")
        if geo is not None:
            self.restoreGeometry(geo)
        else:
            self.resize(1400, 900)
        state = self.settings.value("window_state")
        if state is not None:
            self.restoreState(state)
        tab = self.settings.value("tab")
        if tab is not None:
            self.tabs.setCurrentIndex(int(tab))

    def show_panel(self, name: str) -> bool:
        """Bring panel `name` (case-insensitive; 'Viewer' too) to the front."""
        for i in range(self.tabs.count()):
            if self.tabs.tabText(i).lower() == name.lower():
                self.tabs.setCurrentIndex(i)
                return True
        return False

    def closeEvent(self, event: QCloseEvent) -> None:  # noqa: N802 - Qt override
        if self.jobs.busy:
            answer = QMessageBox.question(self, "Job running", "A job is running. Cancel it and quit?")
            if answer != QMessageBox.StandardButton.Yes:
                event.ignore()
                return
            self.jobs.cancel()
            self.jobs.wait()
        if self.persist_layout:
            self.settings.setValue("geometry", self.saveGeometry())
            self.settings.setValue("window_state", self.saveState())
            self.settings.setValue("tab", self.tabs.currentIndex())
        if self.project is not None:
            self.project.close()
        super().closeEvent(event)
