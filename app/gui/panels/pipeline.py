"""The Pipeline page: the welcome page without a project; with one, every stage's status, run and cancel.

Stages come from the one registry, app/jobs/stage.py STAGES (ingest → calibrate → track → reconstruct →
corpus → train → evaluate → report), one row each under the stage's own name. Each row shows the stage's
status as `stage.status` derives it from the stage's load() (not run / running / done / stale / failed),
what it means, and a Run button that starts the stage as a background job (RunStageCommand) with progress
and cancel; a failed run keeps its reason on the row. Without a project the page lists recent projects
and offers New, Open and the demo.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QListWidget,
    QProgressBar,
    QPushButton,
    QStackedWidget,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.gui.panels.base import PanelBase
from app.jobs.stage import STAGES, statuses

if TYPE_CHECKING:
    from app.gui.main_window import MainWindow
    from capture.project import Project

COLOURS = {"done": "#2e7d32", "stale": "#b26a00", "failed": "#c62828",
           "running": "#1565c0", "not run": "#616161"}
DEMO_DIR = Path.cwd() / "demo-project"


class Panel(PanelBase):
    """Welcome page (no project) or the stage table of the open project."""

    LAZY = False  # the first page: it shows every stage's status at once

    HELP = ("<p>One row per stage, in order. <b>Status</b>: " + " · ".join(
        f"<span style='color: {c}'>{s}</span>" for s, c in COLOURS.items()) + " — <i>stale</i> means a stage "
            "it needs produced other outputs since it ran; <i>not run</i> also covers a run whose outputs are "
            "gone. Run starts a stage "
            "as a background job (progress below the table, Cancel or Esc stops it); a failed run keeps its "
            "reason on the row.</p>")

    def __init__(self, window: MainWindow) -> None:
        super().__init__(window)
        self.failures: dict[str, str] = {}
        self.notes: dict[str, str] = {}     # what a finished stage's result says about how it ran
        self.running: str | None = None
        self.stack = QStackedWidget()
        self.stack.addWidget(self._welcome())
        self.stack.addWidget(self._stages())
        QVBoxLayout(self).addWidget(self.stack)
        window.jobs.job_progress.connect(self._progress)
        window.jobs.job_finished.connect(self._job_finished)
        self.set_project(None)

    # -- construction ------------------------------------------------------------------------------
    def _welcome(self) -> QWidget:
        page = QWidget()
        lay = QVBoxLayout(page)
        title = QLabel("<h2>Head-pose workstation</h2><p>From multi-view footage of people talking to models "
                       "that predict head pose from speech. Open a project to see its pipeline.</p>")
        title.setWordWrap(True)
        lay.addWidget(title)
        row = QHBoxLayout()
        for text, fn, tip in (("New project…", self.window_.new_project_dialog, "Ctrl+N"),
                              ("Open project…", self.window_.open_project_dialog, "Ctrl+O"),
                              ("Open the demo", self.open_demo, "the synthetic demo project made by `headpose demo`")):
            b = QPushButton(text)
            b.setToolTip(tip)
            b.clicked.connect(fn)
            row.addWidget(b)
        row.addStretch(1)
        lay.addLayout(row)
        lay.addWidget(QLabel("Recent projects (double-click to open):"))
        self.recent = QListWidget()
        self.recent.itemActivated.connect(lambda item: self.window_.open_project(item.text()))
        lay.addWidget(self.recent, 1)
        self.demo_hint = QLabel("")
        self.demo_hint.setWordWrap(True)
        lay.addWidget(self.demo_hint)
        return page

    def _stages(self) -> QWidget:
        page = QWidget()
        lay = QVBoxLayout(page)
        self.heading = QLabel("")
        lay.addWidget(self.heading)
        self.table = QTableWidget(len(STAGES), 4)
        self.table.setHorizontalHeaderLabels(["Stage", "Status", "What it means", ""])
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        hdr = self.table.horizontalHeader()
        self.table.setProperty("keep_columns", True)
        for col, mode in enumerate((QHeaderView.ResizeMode.ResizeToContents, QHeaderView.ResizeMode.ResizeToContents,
                                    QHeaderView.ResizeMode.Stretch, QHeaderView.ResizeMode.ResizeToContents)):
            hdr.setSectionResizeMode(col, mode)
        self.run_buttons: dict[str, QPushButton] = {}
        for i, stage in enumerate(STAGES):
            self.table.setItem(i, 0, QTableWidgetItem(stage.title))
            b = QPushButton("Run")
            b.setToolTip(f"run {stage.title.lower()} as a background job (Esc cancels)")
            b.clicked.connect(lambda _=False, s=stage.name: self.run_stage(s))
            self.table.setCellWidget(i, 3, b)
            self.run_buttons[stage.name] = b
        lay.addWidget(self.table, 1)
        row = QHBoxLayout()
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress_label = QLabel("")
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("cancel the running stage (Esc)")
        self.cancel_button.clicked.connect(self.window_.jobs.cancel)
        refresh = QPushButton("Refresh")
        refresh.clicked.connect(self.refresh)
        for w in (self.progress_label, self.progress, self.cancel_button, refresh):
            row.addWidget(w)
        lay.addLayout(row)
        return page

    # -- state ---------------------------------------------------------------------------------------
    def set_project(self, project: Project | None) -> None:
        """Welcome page without a project, the stage table with one."""
        self.failures.clear()
        self.stack.setCurrentIndex(0 if project is None else 1)
        if project is None:
            self.recent.clear()
            self.recent.addItems(self.window_.recent_projects())
            self.demo_hint.setText("" if DEMO_DIR.exists() else
                                   "No demo project here yet: `bash scripts/demo.sh` (or `headpose demo`) makes one.")
            return
        self.heading.setText(f"<b>{project.name}</b> — {project.root}")
        self.refresh()

    def refresh(self) -> None:
        """Re-read every stage's status from the project."""
        project = self.window_.project
        if project is None:
            return
        try:
            st = statuses(project)
        except Exception as e:  # noqa: BLE001 - a status that cannot be read is shown, not raised
            self.window_.show_error(e)
            return
        for i, stage in enumerate(STAGES):
            s = st[stage.name]
            state, detail = s.state, s.detail
            if stage.name == self.running:
                state, detail = "running", "in progress"
            elif stage.name in self.failures:
                state, detail = "failed", self.failures[stage.name]
            item = QTableWidgetItem(state)
            item.setForeground(Qt.GlobalColor.black)
            item.setData(Qt.ItemDataRole.ForegroundRole, _colour(state))
            self.table.setItem(i, 1, item)
            d = QTableWidgetItem(detail)
            d.setToolTip(detail)
            self.table.setItem(i, 2, d)
            self.run_buttons[stage.name].setEnabled(self.running is None)
        self.cancel_button.setEnabled(self.running is not None)

    def state_of(self, name: str) -> str:
        """The status text shown for stage `name` (for tests and the status bar)."""
        row = [s.name for s in STAGES].index(name)
        return self.table.item(row, 1).text()

    # -- running -------------------------------------------------------------------------------------
    def run_stage(self, name: str) -> bool:
        """Start stage `name` as a background job; its row shows running, then done or failed."""
        project = self.window_.project
        if project is None:
            return False
        from app.gui.commands import RunStageCommand

        stage = next(s for s in STAGES if s.name == name)
        self.failures.pop(name, None)
        started = RunStageCommand(stage.name, title=stage.title).execute(
            self.window_.jobs, project, on_done=lambda r: self._finished(name, r),
            on_error=lambda e: self._failed(name, e))
        if not started:
            self.window_.status("Another job is running; cancel it first (Esc).")
            return False
        self.running = name
        self.progress.setValue(0)
        self.refresh()
        return True

    def _progress(self, title: str, fraction: float, message: str) -> None:
        if self.running is not None:
            self.progress.setValue(int(1000 * fraction))
            self.progress_label.setText(f"{title}: {message}")

    def _finished(self, name: str, result=None) -> None:
        self.running = None
        self.progress.setValue(1000)
        note = result.get("note", "") if isinstance(result, dict) else str(getattr(result, "note", "") or "")
        self.notes[name] = note
        self.progress_label.setText(f"{name} finished" + (f" ({note})" if note else ""))
        self.progress_label.setToolTip(note)
        self.refresh()

    def _failed(self, name: str, error: Exception) -> None:
        self.running = None
        self.failures[name] = str(error).splitlines()[0] if str(error) else error.__class__.__name__
        self.progress_label.setText(f"{name} failed")
        self.refresh()

    def _job_finished(self, title: str, _result) -> None:
        if title.endswith("(cancelled)") and self.running is not None:
            self.running = None
            self.progress_label.setText(f"{title}")
            self.refresh()

    def open_demo(self) -> None:
        """Open ./demo-project when it exists; else say how to make it."""
        if DEMO_DIR.exists():
            self.window_.open_project(DEMO_DIR)
        else:
            self.window_.show_error("There is no demo project in this folder yet: run `bash scripts/demo.sh` "
                                    "(or `headpose demo`) to generate it, then open it.")


def _colour(state: str):
    """The brush for a status text."""
    from PySide6.QtGui import QBrush, QColor

    return QBrush(QColor(COLOURS.get(state, "#000000")))
