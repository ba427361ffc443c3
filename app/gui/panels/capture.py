"""Capture page: record a scripted session live (cameras, microphones, prompter) into a new take.

The operator names the take, loads a script (.csv / .toml), checks each rig camera's and subject's device,
and starts. Every camera shows a live preview and every microphone a level meter, read ten times a second
from each stream's latest-frame slot, which never makes a capture process wait. Next / Retake / Skip (also
Space, R, S) step through the script; the prompter window shows the line to the speaker (full screen on a
second screen, mirrored for a beam splitter). Stop ends the take: its utterances are written from the log.
"""

from __future__ import annotations

import math
from typing import Any

from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import QImage, QPixmap
from PySide6.QtWidgets import (
    QCheckBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QGridLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QProgressBar,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.gui.panels.base import PanelBase
from app.gui.prompter import PrompterWindow

TEST_CAMERA = "lavfi:testsrc2=size=640x480:rate={fps}"
TEST_MIC = "lavfi:sine=frequency={hz}:sample_rate=48000"


class Panel(PanelBase):
    """Live capture of a scripted session."""

    HELP = ("<p>Records a take live. Each camera's box is its live preview (ten pictures a second at most); "
            "the bar under each microphone is its level (RMS, dBFS from -60 to 0). <b>CLIP</b> in red: the "
            "microphone reached full scale; <b>DROP n</b>: the camera lost n frames; a stream that stopped says "
            "why. Every prompter action is logged on the capture clock; when the take stops each line read "
            "becomes an utterance with its speaker, text and style.</p>")

    def __init__(self, window) -> None:
        super().__init__(window)
        self.session: Any = None
        self.result: Any = None
        self.prompter = PrompterWindow(on_key=self.action)
        self._seq: dict[str, int] = {}
        self._build()
        self.timer = QTimer(self)
        self.timer.setInterval(100)
        self.timer.timeout.connect(self.refresh_live)
        self.add_shortcuts({"Space": lambda: self.action("next"), "R": lambda: self.action("retake"),
                            "S": lambda: self.action("skip")},
                           {"Space": "next line (the current one is done)", "R": "retake the current line",
                            "S": "skip the current line"})
        self.set_project(None)

    # -- layout -------------------------------------------------------------------------------------
    def _build(self) -> None:
        lay = QHBoxLayout(self)
        left = QVBoxLayout()
        form = QFormLayout()
        self.take_edit = QLineEdit("T01")
        self.script_edit = QLineEdit()
        self.script_edit.setPlaceholderText("script .csv or .toml (vignette, speaker, text, style); none: just record")
        browse = QPushButton("Browse…")
        browse.clicked.connect(self._browse)
        row = QHBoxLayout()
        row.addWidget(self.script_edit, 1)
        row.addWidget(browse)
        form.addRow("Take", self.take_edit)
        form.addRow("Script", row)
        self.no_devices = QCheckBox("no devices: external recorders, log prompt times by timecode")
        self.tc_offset = QDoubleSpinBox()
        self.tc_offset.setRange(-86400, 86400)
        self.tc_offset.setDecimals(3)
        self.tc_offset.setSuffix(" s")
        self.tc_offset.setToolTip("seconds to add to this computer's clock to match the recorders' timecode")
        self.ltc_edit = QLineEdit()
        self.ltc_edit.setPlaceholderText("LTC audio input, e.g. alsa:hw:1 (empty: this computer's clock)")
        form.addRow(self.no_devices)
        form.addRow("Timecode offset", self.tc_offset)
        form.addRow("LTC input", self.ltc_edit)
        left.addLayout(form)
        self.devices = QTableWidget(0, 3)
        self.devices.setHorizontalHeaderLabels(["Stream", "Kind", "Device"])
        self.devices.horizontalHeader().setSectionResizeMode(2, QHeaderView.ResizeMode.Stretch)
        self.devices.verticalHeader().setVisible(False)
        left.addWidget(QLabel("Devices (empty: not recorded; `headpose record --list-devices` lists them)"))
        left.addWidget(self.devices, 1)
        buttons = QHBoxLayout()
        self.start_button = QPushButton("Start")
        self.start_button.setToolTip("open the devices, start the take and show the first line")
        self.start_button.clicked.connect(self.start_session)
        self.next_button = QPushButton("Next")
        self.retake_button = QPushButton("Retake")
        self.skip_button = QPushButton("Skip")
        self.stop_button = QPushButton("Stop")
        self.stop_button.setToolTip("end the take and write its utterances")
        self.next_button.clicked.connect(lambda: self.action("next"))
        self.retake_button.clicked.connect(lambda: self.action("retake"))
        self.skip_button.clicked.connect(lambda: self.action("skip"))
        self.stop_button.clicked.connect(self.stop_session)
        for b in (self.start_button, self.next_button, self.retake_button, self.skip_button, self.stop_button):
            buttons.addWidget(b)
        left.addLayout(buttons)
        prow = QHBoxLayout()
        show_p = QPushButton("Prompter window")
        show_p.setToolTip("show the prompter (full screen on a second screen)")
        show_p.clicked.connect(self.prompter.place_on_second_screen)
        self.mirror = QCheckBox("mirror (beam splitter)")
        self.mirror.toggled.connect(self.prompter.set_mirrored)
        prow.addWidget(show_p)
        prow.addWidget(self.mirror)
        prow.addStretch(1)
        left.addLayout(prow)
        lay.addLayout(left, 2)
        right = QVBoxLayout()
        self.line_label = QLabel("No session running: load a script and press Start.")
        self.line_label.setWordWrap(True)
        self.line_label.setStyleSheet("font-size: 18pt;")
        self.state_label = QLabel("")
        self.state_label.setWordWrap(True)
        right.addWidget(self.line_label)
        right.addWidget(self.state_label)
        self.live_box = QWidget()
        self.live_grid = QGridLayout(self.live_box)
        self.live_grid.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        right.addWidget(self.live_box, 1)
        lay.addLayout(right, 3)
        self._set_running(False)

    def _browse(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Session script", "", "Scripts (*.csv *.toml)")
        if path:
            self.script_edit.setText(path)

    def set_project(self, project) -> None:
        """Fill the device table from the rig (virtual test sources until real devices are typed in)."""
        if project is None:
            self.show_empty("Open a project to record takes into it (File ▸ Open, or `headpose new`).")
            return
        self.hide_empty()
        rig = project.config.rig
        rows = [(c.name, "camera", TEST_CAMERA.format(fps=float(rig.frame_rate))) for c in rig.cameras]
        rows += [(s.name, "microphone", TEST_MIC.format(hz=440 + 220 * i)) for i, s in enumerate(rig.subjects)]
        self.devices.setRowCount(len(rows))
        for r, (name, kind, dev) in enumerate(rows):
            for c, text in enumerate((name, kind, dev)):
                item = QTableWidgetItem(text)
                item.setToolTip(text)
                if c < 2:
                    item.setFlags(item.flags() & ~Qt.ItemFlag.ItemIsEditable)
                self.devices.setItem(r, c, item)
        n = 1
        while f"T{n:02d}" in project.config.takes:
            n += 1
        self.take_edit.setText(f"T{n:02d}")

    def device_map(self) -> tuple[dict[str, str], dict[str, str]]:
        """({camera: device}, {subject: device}) from the table (empty devices left out)."""
        cams, mics = {}, {}
        for r in range(self.devices.rowCount()):
            name, kind = self.devices.item(r, 0).text(), self.devices.item(r, 1).text()
            dev = (self.devices.item(r, 2).text() if self.devices.item(r, 2) else "").strip()
            if dev:
                (cams if kind == "camera" else mics)[name] = dev
        return cams, mics

    def set_device(self, name: str, device: str) -> None:
        """Set one stream's device (empty: not recorded)."""
        for r in range(self.devices.rowCount()):
            if self.devices.item(r, 0).text() == name:
                self.devices.setItem(r, 2, QTableWidgetItem(device))

    # -- the session ----------------------------------------------------------------------------------
    def start_session(self) -> None:
        """Open the devices and start the take (off the GUI thread); the first line shows when it runs."""
        from app.jobs.session import SessionRun, Settings

        project = self.window_.project
        if project is None or self.session is not None:
            return
        cams, mics = self.device_map()
        try:
            st = Settings.for_project(project, script=self.script_edit.text().strip(),
                                      take=self.take_edit.text().strip(), cameras=cams, audio=mics,
                                      no_devices=self.no_devices.isChecked() or None,
                                      timecode_offset_s=self.tc_offset.value(),
                                      ltc=self.ltc_edit.text().strip() or None)
            sess = SessionRun(project, st)
        except Exception as e:  # noqa: BLE001 - shown as a dialog that says what to do
            self.window_.show_error(e)
            return
        self.result = None
        self.state_label.setText("opening devices…")
        self.start_button.setEnabled(False)
        if not getattr(self, "_watching_failures", False):
            self.window_.jobs.job_failed.connect(self._start_failed)
            self._watching_failures = True
        self.window_.run_job(lambda ctx: sess.start(), title="Capture: opening devices",
                             on_done=lambda _r: self._started(sess))

    def _start_failed(self, title: str, error: object) -> None:
        """A device did not open (the error dialog says which): ready to start again."""
        if title.startswith("Capture: opening") and self.session is None:
            self.start_button.setEnabled(True)
            self.state_label.setText("")
        elif title.startswith("Capture: writing"):
            self._stopping = False
            self.state_label.setText("writing the take failed: see the message")

    def _started(self, sess) -> None:
        """The take runs: show the first line, build the live view, start the meters."""
        self.session = sess
        self._build_live()
        self._set_running(True)
        self.timer.start()
        self._show_line()

    def action(self, name: str) -> None:
        """Next / Retake / Skip on the running session; after the last line the take stops."""
        if self.session is None or self.session.prompter is None:
            return
        if not self.session.prompter.lines:
            return  # recording without a script: only Stop ends it
        getattr(self.session.prompter, name)()
        self._show_line()
        if self.session.prompter.done:
            self.stop_session()

    def stop_session(self) -> None:
        """End the take and write its utterances (off the GUI thread)."""
        sess = self.session
        if sess is None or getattr(self, "_stopping", False):
            return
        self._stopping = True
        self.state_label.setText("stopping: writing the take…")
        self.window_.run_job(lambda ctx: sess.finish(), title="Capture: writing the take", on_done=self._finished)

    def _finished(self, result) -> None:
        self.timer.stop()
        self.result = result
        self.session = None
        self._stopping = False
        self._set_running(False)
        self.line_label.setText(f"Take {result.take} written: {result.utterances} utterances, "
                                f"{result.lines_read} lines read, {result.lines_skipped} skipped.")
        self.state_label.setText(f"prompt log {result.log}")
        self.prompter.show_line("", "Thank you: the take is written.")
        self.window_.project_changed.emit(self.window_.project)

    def _show_line(self) -> None:
        """The current line on the page and on the prompter."""
        p = self.session.prompter
        line = p.current
        nxt = p.lines[p.index + 1] if 0 <= p.index + 1 < len(p.lines) else None
        if not p.lines:
            self.line_label.setText("Recording without a script: Stop ends the take.")
            return
        if line is None:
            self.line_label.setText("End of the script.")
            self.prompter.show_line("", "End of the script.")
            return
        self.line_label.setText(f"[{p.index + 1}/{len(p.lines)}] {line.speaker}"
                                f"{' · ' + line.style if line.style else ''}: {line.text}")
        self.prompter.show_line(line.speaker, line.text, line.style,
                                f"{nxt.speaker}: {nxt.text}" if nxt is not None else "")

    def _set_running(self, running: bool) -> None:
        self.start_button.setEnabled(not running)
        for b in (self.next_button, self.retake_button, self.skip_button, self.stop_button):
            b.setEnabled(running)
        self.devices.setEnabled(not running)

    # -- live view ------------------------------------------------------------------------------------
    def _build_live(self) -> None:
        """One preview per camera, one meter per microphone."""
        while self.live_grid.count():
            w = self.live_grid.takeAt(0).widget()
            if w is not None:
                w.deleteLater()
        self.previews: dict[str, QLabel] = {}
        self.meters: dict[str, QProgressBar] = {}
        self.warnings: dict[str, QLabel] = {}
        cap = self.session.capture
        if cap is None:
            self.live_grid.addWidget(QLabel("No devices: prompt times are logged against the timecode clock."), 0, 0)
            return
        for i, name in enumerate(cap.settings.cameras):
            box = QLabel(name)
            box.setFixedSize(200, 150)
            box.setAlignment(Qt.AlignmentFlag.AlignCenter)
            box.setStyleSheet("background: #202020; color: #c0c0c0;")
            warn = QLabel("")
            self.live_grid.addWidget(box, (i // 3) * 2, i % 3)
            self.live_grid.addWidget(warn, (i // 3) * 2 + 1, i % 3)
            self.previews[name], self.warnings[name] = box, warn
        base = ((len(cap.settings.cameras) + 2) // 3) * 2
        for j, name in enumerate(cap.settings.audio):
            bar = QProgressBar()
            bar.setRange(-60, 0)
            bar.setFormat(f"{name} %v dBFS")
            warn = QLabel("")
            self.live_grid.addWidget(bar, base + j, 0, 1, 2)
            self.live_grid.addWidget(warn, base + j, 2)
            self.meters[name], self.warnings[name] = bar, warn

    def refresh_live(self) -> None:
        """Copy each camera's newest preview and each microphone's level (never waits on a stream)."""
        if self.session is None or self.session.capture is None:
            return
        rec = self.session.capture.recorder
        for name, box in self.previews.items():
            img, self._seq[name] = rec.preview(name, self._seq.get(name, -1))
            if img is not None:
                qimg = QImage(img.data, img.shape[1], img.shape[0], img.shape[1] * 3, QImage.Format.Format_RGB888)
                box.setPixmap(QPixmap.fromImage(qimg.copy()).scaled(box.size(), Qt.AspectRatioMode.KeepAspectRatio))
            live = rec.live(name)
            text = f"{live['written']} frames" + (f"  DROP {live['dropped']}" if live["dropped"] else "")
            self._warn(name, text + (f"  {live['problem']}" if live["problem"] else ""),
                       bool(live["dropped"] or live["problem"]))
        for name, bar in self.meters.items():
            live = rec.live(name)
            bar.setValue(int(max(-60.0, 20 * math.log10(max(live["rms"], 1e-6)))))
            bad = live["clipped"] or live["problem"]
            self._warn(name, "CLIP" if live["clipped"] else (live["problem"] or ""), bool(bad))
        self.state_label.setText(f"recording {self.session.capture.now_s():6.1f} s")

    def _warn(self, name: str, text: str, bad: bool) -> None:
        lab = self.warnings[name]
        lab.setText(text)
        lab.setToolTip(text)
        lab.setStyleSheet("color: #d03030; font-weight: bold;" if bad else "")
