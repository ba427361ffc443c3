"""New-take wizard: drop a day's files in, assign them to cameras and subjects, preview, import."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QImage, QPixmap
from PySide6.QtWidgets import (
    QButtonGroup,
    QComboBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QListWidget,
    QPushButton,
    QRadioButton,
    QTableWidget,
    QVBoxLayout,
    QWizard,
    QWizardPage,
)

from capture.ingest import AUDIO_EXTENSIONS, VIDEO_EXTENSIONS, assign_files
from capture.media import VideoReader
from geometry.errors import InputError

NONE = "(none)"


class DropList(QListWidget):
    """A list that accepts files dragged from the desktop."""

    def __init__(self, on_files) -> None:
        super().__init__()
        self.on_files = on_files
        self.setAcceptDrops(True)
        self.setDragDropMode(QListWidget.DragDropMode.DropOnly)

    def dragEnterEvent(self, event) -> None:  # noqa: N802 - Qt override
        if event.mimeData().hasUrls():
            event.acceptProposedAction()

    dragMoveEvent = dragEnterEvent  # noqa: N815

    def dropEvent(self, event) -> None:  # noqa: N802 - Qt override
        self.on_files([u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()])
        event.acceptProposedAction()


def thumbnail(path: str, height: int = 72) -> QPixmap:
    """A small preview of a video's first frame (empty pixmap when unreadable)."""
    try:
        with VideoReader(path) as r:
            img = np.ascontiguousarray(r.frame(0)[..., ::-1])
    except (InputError, IndexError):
        return QPixmap()
    h, w = img.shape[:2]
    q = QImage(img.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()
    return QPixmap.fromImage(q).scaledToHeight(height, Qt.TransformationMode.SmoothTransformation)


class ImportWizard(QWizard):
    """Three pages: take name, files (assignment + previews + mode), confirm. Importing runs as a job."""

    def __init__(self, window) -> None:
        super().__init__(window)
        self.window_ = window
        self.project = window.project
        self.files: list[str] = []
        self.setWindowTitle("Import take")
        self.addPage(self._take_page())
        self.addPage(self._files_page())
        self.addPage(self._confirm_page())
        self.report = None

    # -- pages ----------------------------------------------------------------------------------
    def _take_page(self) -> QWizardPage:
        page = QWizardPage()
        page.setTitle("Take")
        form = QFormLayout(page)
        n = len(self.project.config.takes) + 1
        self.take_edit = QLineEdit(f"T{n:02d}")
        self.scene_edit = QLineEdit()
        self.scene_edit.setPlaceholderText("e.g. A-01-0184")
        form.addRow("Take name", self.take_edit)
        form.addRow("Scene id", self.scene_edit)
        return page

    def _files_page(self) -> QWizardPage:
        page = QWizardPage()
        page.setTitle("Files")
        page.setSubTitle("Drop camera files and lavalier WAVs here; they are assigned by name. Fix any row by hand.")
        lay = QVBoxLayout(page)
        self.drop = DropList(self.add_files)
        self.drop.setMaximumHeight(90)
        add = QPushButton("Add files…")
        add.clicked.connect(self._browse)
        lay.addWidget(self.drop)
        lay.addWidget(add)
        rig = self.project.config.rig
        self.streams = [("camera", c.name) for c in rig.cameras] + [("audio", s.name) for s in rig.subjects]
        self.table = QTableWidget(len(self.streams), 3)
        self.table.setHorizontalHeaderLabels(["Stream", "File", "Preview"])
        self.combos: dict[str, QComboBox] = {}
        self.previews: dict[str, QLabel] = {}
        for row, (kind, name) in enumerate(self.streams):
            self.table.setCellWidget(row, 0, QLabel(f"{kind}: {name}"))
            combo = QComboBox()
            combo.addItem(NONE)
            combo.currentTextChanged.connect(lambda text, n=name: self._preview(n, text))
            self.combos[name] = combo
            self.table.setCellWidget(row, 1, combo)
            label = QLabel()
            self.previews[name] = label
            self.table.setCellWidget(row, 2, label)
        self.table.setColumnWidth(1, 360)
        lay.addWidget(self.table)
        modes = QHBoxLayout()
        self.mode_group = QButtonGroup(self)
        for i, (text, mode) in enumerate((("Reference in place", "reference"), ("Copy into project", "copy"),
                                          ("Link into project", "link"))):
            b = QRadioButton(text)
            b.setProperty("mode", mode)
            b.setChecked(i == 0)
            self.mode_group.addButton(b)
            modes.addWidget(b)
        lay.addLayout(modes)
        return page

    def _confirm_page(self) -> QWizardPage:
        page = QWizardPage()
        page.setTitle("Import")
        lay = QVBoxLayout(page)
        self.summary = QLabel()
        self.summary.setWordWrap(True)
        lay.addWidget(self.summary)
        page.initializePage = self._summarise
        return page

    # -- behaviour ------------------------------------------------------------------------------
    def _browse(self) -> None:
        exts = " ".join(f"*{e}" for e in sorted(VIDEO_EXTENSIONS | AUDIO_EXTENSIONS))
        paths, _ = QFileDialog.getOpenFileNames(self, "Media files", "", f"Media ({exts})")
        self.add_files(paths)

    def add_files(self, paths: list[str]) -> None:
        """Add files to the pool and assign the unassigned streams by name."""
        new = [str(Path(p)) for p in paths if str(Path(p)) not in self.files]
        self.files += new
        for p in new:
            self.drop.addItem(p)
            for combo in self.combos.values():
                combo.addItem(p)
        cams, audio, _ = assign_files(self.files, self.project.config.rig)
        for name, path in {**cams, **audio}.items():
            if self.combos[name].currentText() == NONE:
                self.combos[name].setCurrentText(path)

    def _preview(self, stream: str, path: str) -> None:
        label = self.previews[stream]
        if path == NONE or Path(path).suffix.lower() in AUDIO_EXTENSIONS:
            label.clear()
            return
        label.setPixmap(thumbnail(path))

    def assignment(self) -> tuple[dict[str, str], dict[str, str]]:
        """(cameras, audio) as currently chosen."""
        cams, audio = {}, {}
        for kind, name in self.streams:
            value = self.combos[name].currentText()
            if value != NONE:
                (cams if kind == "camera" else audio)[name] = value
        return cams, audio

    def mode(self) -> str:
        """reference / copy / link."""
        return self.mode_group.checkedButton().property("mode")

    def _summarise(self) -> None:
        cams, audio = self.assignment()
        lines = [f"Take {self.take_edit.text()} ({self.mode()}):"]
        lines += [f"  {k}: {v}" for k, v in {**cams, **audio}.items()]
        if not cams:
            lines.append("No camera file assigned: go back and assign at least one.")
        self.summary.setText("\n".join(lines))

    def accept(self) -> None:
        """Start the import job; the wizard closes and the report arrives in the status bar."""
        from app.gui.commands import RunStageCommand
        from app.jobs.ingest import Settings

        cams, audio = self.assignment()
        if not cams:
            self.window_.show_error("Assign at least one camera file before importing.")
            return
        name = self.take_edit.text().strip()
        replace = name in self.project.config.takes
        if replace and not self.confirm_replace(name):
            return
        st = Settings.for_project(self.project, take=name, cameras=cams, audio=audio, mode=self.mode(),
                                  scene=self.scene_edit.text().strip(), replace=replace)
        cmd = RunStageCommand("ingest", st, title=f"import {name}")
        if not cmd.execute(self.window_.jobs, self.project, on_done=self._imported):
            self.window_.status("Another job is running; cancel it first (Esc).")
        super().accept()

    def confirm_replace(self, name: str) -> bool:
        """Ask before replacing an existing take (its cameras and audio become the ones assigned here)."""
        from PySide6.QtWidgets import QMessageBox

        answer = QMessageBox.question(self, "Replace take", f"Take {name} already exists. Replace it?")
        return answer == QMessageBox.StandardButton.Yes

    def _imported(self, report) -> None:
        self.report = report
        self.window_.set_project(self.project)
        self.window_.status(f"Imported {report.take}: offsets {report.video_offsets}"
                            + (f"; {len(report.warnings)} warning(s)" if report.warnings else ""))
