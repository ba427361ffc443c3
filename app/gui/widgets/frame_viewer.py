"""Plays any camera stream of a take, with the take's audio waveform and a time cursor underneath.

Keys: Right/Left step one frame, Shift+Right/Left ten, Home/End first/last, Space play/pause.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSlider,
    QVBoxLayout,
    QWidget,
)

from capture.media import VideoReader, read_audio
from capture.project import Project
from capture.rates import THESIS_FPS
from capture.timecode import from_frames


def waveform_envelope(samples: np.ndarray, rate: int, bins: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """(time_s, amplitude) of a min/max envelope with at most 2*bins points, for the timelines that take a
    fixed envelope (the Tracking and Review panels'); a plot curve draws the samples themselves with
    pyqtgraph's peak downsampling and clip-to-view instead (FrameViewer, the Reconstruction panel)."""
    n = len(samples)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    step = max(1, n // bins)
    m = (n // step) * step
    blocks = samples[:m].reshape(-1, step)
    lo, hi = blocks.min(axis=1), blocks.max(axis=1)
    t = (np.arange(len(lo)) * step + step / 2) / rate
    return np.repeat(t, 2), np.stack([lo, hi], axis=1).ravel()



def no_footage_text(local_frame: int, frames: int, offset_frames: int) -> str:
    """Why a camera shows no picture at a take frame, and when its footage starts (or ended): its recording
    begins `offset_frames` into the take and lasts `frames` frames."""
    if local_frame < 0:
        return f"not recording yet: footage from frame {offset_frames}"
    return f"not recording: footage ended at frame {offset_frames + frames - 1}"

class FrameViewer(QWidget):
    """Camera picker, image view, waveform with cursor, slider and play button for one take."""

    frame_changed = Signal(int)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.project: Project | None = None
        self.take_name: str | None = None
        self.readers: dict[str, VideoReader] = {}
        self.fps = THESIS_FPS
        self.frame_index = 0
        self.frame_count = 0
        self._build()

    # -- layout ---------------------------------------------------------------------------------
    def _build(self) -> None:
        lay = QVBoxLayout(self)
        top = QHBoxLayout()
        self.camera_box = QComboBox()
        self.camera_box.setToolTip("Camera stream to show")
        self.camera_box.currentTextChanged.connect(lambda _: self.show_frame(self.frame_index))
        self.play_button = QPushButton("Play")
        self.play_button.setToolTip("Play / pause (Space)")
        self.play_button.clicked.connect(self.toggle_play)
        self.position_label = QLabel("no take")
        self.lock = QCheckBox("lock frame")
        self.lock.setToolTip("keep the viewer's own frame instead of following the shared cursor")
        top.addWidget(QLabel("Camera"))
        top.addWidget(self.camera_box)
        top.addWidget(self.play_button)
        top.addWidget(self.lock)
        top.addStretch(1)
        top.addWidget(self.position_label)
        lay.addLayout(top)
        self.image_widget = pg.GraphicsLayoutWidget()
        self.view = self.image_widget.addViewBox(lockAspect=True, invertY=True)
        self.image = pg.ImageItem(axisOrder="row-major")
        self.view.addItem(self.image)
        lay.addWidget(self.image_widget, 5)
        self.wave = pg.PlotWidget()
        self.wave.setMaximumHeight(130)
        self.wave.setLabel("bottom", "time", units="s")
        self.wave.setMouseEnabled(y=False)
        self.wave_curve = self.wave.plot(pen=pg.mkPen((90, 160, 230), width=1))
        # every sample is given; pyqtgraph draws the visible stretch as each pixel column's min and max
        self.wave_curve.setDownsampling(auto=True, method="peak")
        self.wave_curve.setClipToView(True)
        self.cursor = pg.InfiniteLine(pos=0, angle=90, movable=True, pen=pg.mkPen((230, 80, 60), width=2))
        self.cursor.sigPositionChangeFinished.connect(self._cursor_dragged)
        self.wave.addItem(self.cursor)
        lay.addWidget(self.wave, 1)
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.valueChanged.connect(self.show_frame)
        lay.addWidget(self.slider)
        self.timer = QTimer(self)
        self.timer.timeout.connect(lambda: self.step(1, wrap=True))
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)

    KEYS: tuple[tuple[str, str], ...] = (("Right / Left", "step one frame"), ("Shift+Right / Shift+Left", "step ten"),
                                         ("Home / End", "first / last frame"), ("Space", "play / pause"))

    def keyPressEvent(self, event) -> None:  # noqa: N802 - Qt override
        """Right/Left step a frame (Shift: ten), Home/End jump, Space plays; other keys go to the parent."""
        shift = bool(event.modifiers() & Qt.KeyboardModifier.ShiftModifier)
        key = event.key()
        if key in (Qt.Key.Key_Right, Qt.Key.Key_Left):
            self.step((10 if shift else 1) * (1 if key == Qt.Key.Key_Right else -1))
        elif key == Qt.Key.Key_Home:
            self.show_frame(0)
        elif key == Qt.Key.Key_End:
            self.show_frame(self.frame_count - 1)
        elif key == Qt.Key.Key_Space:
            self.toggle_play()
        else:
            super().keyPressEvent(event)
            return
        event.accept()

    # -- data -----------------------------------------------------------------------------------
    def set_project(self, project: Project | None) -> None:
        """Forget the current take; remember the project."""
        self.close_readers()
        self.project = project
        self.take_name = None
        self.camera_box.clear()
        self.position_label.setText("no take")

    def set_take(self, take_name: str) -> None:
        """Open every camera stream and the audio of a take and show its first frame."""
        if self.project is None:
            return
        self.close_readers()
        take = self.project.take(take_name)
        self.take_name = take_name
        self.fps = self.project.config.rig.frame_rate
        self.readers = {cam: VideoReader(self.project.resolve(ref.path), pixel_format="rgb24")
                        for cam, ref in take.cameras.items()}
        self.frame_count = take.frames or max((len(r) for r in self.readers.values()), default=0)
        self.camera_box.blockSignals(True)
        self.camera_box.clear()
        self.camera_box.addItems(sorted(self.readers))
        self.camera_box.blockSignals(False)
        self._load_waveform(take)
        self.slider.blockSignals(True)
        self.slider.setRange(0, max(0, self.frame_count - 1))
        self.slider.blockSignals(False)
        self.frame_index = -1
        first = take.cameras[self.camera_box.currentText()].offset_frames if self.readers else 0
        self.show_frame(max(0, int(first)))  # the first frame the shown camera recorded

    def _load_waveform(self, take) -> None:
        """Draw the envelope of the first subject's audio (or nothing when the take has none)."""
        self.wave_curve.setData([], [])
        if not take.audio:
            return
        ref = take.audio[sorted(take.audio)[0]]
        samples, rate = read_audio(self.project.resolve(ref.path), 16000, mixdown=True)
        t = np.arange(len(samples), dtype=np.float64) / rate + ref.start_s(self.fps)  # file time -> take time
        self.wave_curve.setData(t, np.asarray(samples, np.float32))
        self.wave.setXRange(0, self.frame_count / float(self.fps), padding=0.01)

    def close_readers(self) -> None:
        """Release the open video files."""
        for r in self.readers.values():
            r.close()
        self.readers = {}

    # -- navigation -----------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Time of the current frame on the take's clock, in seconds."""
        return self.frame_index / float(self.fps)

    def step(self, delta: int, wrap: bool = False) -> None:
        """Move by `delta` frames (clamped, or wrapping while playing)."""
        if self.frame_count == 0:
            return
        target = self.frame_index + delta
        target = target % self.frame_count if wrap else min(max(target, 0), self.frame_count - 1)
        self.show_frame(target)

    def show_frame(self, index: int) -> None:
        """Display frame `index` of the selected camera and move the cursor."""
        if not self.readers or self.frame_count == 0:
            return
        index = int(min(max(index, 0), self.frame_count - 1))
        cam = self.camera_box.currentText() or sorted(self.readers)[0]
        reader = self.readers[cam]
        ref = self.project.take(self.take_name).cameras[cam]
        local = index - ref.offset_frames
        recording = 0 <= local < len(reader)
        if recording:
            img = reader.frame(local)
            self.image.setImage(img, autoLevels=False, levels=None)
        else:  # never leave another frame's picture up
            self.image.clear()
        changed = index != self.frame_index
        self.frame_index = index
        self.cursor.setValue(self.time_s)
        self.slider.blockSignals(True)
        self.slider.setValue(index)
        self.slider.blockSignals(False)
        tc = from_frames(index, self.fps, self.project.config.rig.drop_frame)
        note = "" if recording else f"   ({cam} {no_footage_text(local, len(reader), ref.offset_frames)})"
        self.position_label.setText(f"frame {index} / {self.frame_count - 1}   {self.time_s:7.3f} s   {tc}{note}")
        if changed:
            self.frame_changed.emit(index)

    def _cursor_dragged(self) -> None:
        self.show_frame(int(round(self.cursor.value() * float(self.fps))))

    def toggle_play(self) -> None:
        """Start or stop playback at the rig's frame rate."""
        if self.timer.isActive():
            self.timer.stop()
            self.play_button.setText("Play")
        elif self.frame_count:
            self.timer.start(int(1000 / float(self.fps)))
            self.play_button.setText("Pause")
