"""A stream's timeline on the take's frame clock: fit error, status band, edit marks, utterances, waveform."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QFont
from PySide6.QtWidgets import QGraphicsItem, QWidget

from app.gui.widgets.stream_view import SOURCE_COLOURS
from capture.store import STATUS


def status_rgba(status: np.ndarray) -> np.ndarray:
    """(1, frames, 4) uint8 colour band for per-frame status codes."""
    lut = np.zeros((256, 4), np.uint8)
    for code, rgb in SOURCE_COLOURS.items():
        lut[code] = (*rgb, 255)
    return lut[np.asarray(status, np.uint8)][None]


# One meaning per colour across the app: green, red, yellow, blue, ... are status colours (SOURCE_COLOURS), so
# the timeline's own marks take colours no status uses.
CURSOR_RGB = (255, 150, 0)            # the current frame (orange)
UTTERANCE_RGBA = (255, 255, 255, 38)  # an utterance span (light)
EXCLUDED_RGBA = (150, 95, 40, 110)    # an excluded span (brown)
EDGE_RGB = (235, 235, 235)            # where an utterance or excluded span starts and ends (white, dashed)
AUDIO_RGBA = (215, 185, 140, 140)     # the audio waveform (tan)
EDGE_PEN = pg.mkPen(EDGE_RGB, width=1, style=Qt.PenStyle.DashLine)
MIN_HEIGHT_PX = 100                   # a strip tall enough to read its band, curve and spans


def _cache(item: QGraphicsItem) -> None:
    """Paint `item` from a device-pixel cache (redrawn only when the item or the zoom changes)."""
    item.setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)


class Timeline(pg.PlotWidget):
    """Click to jump; the orange line is the current frame.

    Left axis: the fit error (grey, in the fitter's units, clipped at 1.2x its 99th percentile); right axis:
    the audio waveform (tan, peak 1). The band under the curve is each frame's status, triangles above it
    mark edited frames, light spans are utterances and brown spans exclusions, each between white dashed
    lines; the orange line is the current frame (see widgets/legend.py).
    """

    frame_clicked = Signal(int)

    def __init__(self, camera: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.camera = camera
        self.setMinimumHeight(MIN_HEIGHT_PX)
        self.setMaximumHeight(140)
        self.setMouseEnabled(y=False)
        self.hideButtons()
        self.error_curve = self.plot(pen=pg.mkPen((230, 230, 230), width=1))
        # the audio gets its own axis (right), on a view box that shares this one's frames
        self.wave_box = pg.ViewBox(enableMouse=False)
        plot = self.getPlotItem()
        plot.showAxis("right")
        plot.scene().addItem(self.wave_box)
        plot.getAxis("right").linkToView(self.wave_box)
        self.wave_box.setXLink(plot.vb)
        self.wave_curve = pg.PlotCurveItem(pen=pg.mkPen(AUDIO_RGBA, width=1))
        self.wave_box.addItem(self.wave_curve)
        self.wave_box.setYRange(-1.1, 3.2, padding=0)      # the trace sits in the upper part of the strip
        plot.vb.sigResized.connect(lambda: self.wave_box.setGeometry(plot.vb.sceneBoundingRect()))
        small = QFont()
        small.setPointSize(7)
        for side in ("left", "right", "bottom"):
            plot.getAxis(side).setStyle(tickFont=small, tickTextOffset=2)
        # rotated axis labels do not fit a strip this low: a caption in the view's corner names both axes
        self.caption = pg.TextItem(f"{camera} — fit error (left axis) · audio, peak 1 (right axis) · x: frame",
                                   color=(220, 220, 220), anchor=(0, 0), fill=pg.mkBrush(0, 0, 0, 190))
        self.caption.setFont(small)
        self.caption.setParentItem(plot.vb)     # in the view box's pixels, not its data coordinates
        self.caption.setPos(4, 0)
        plot.getAxis("left").setWidth(40)
        plot.getAxis("right").setWidth(24)
        plot.getAxis("right").setTicks([[(-1.0, "-1"), (0.0, "0"), (1.0, "1")]])
        plot.getAxis("bottom").setHeight(16)
        self.band = pg.ImageItem(axisOrder="row-major")
        self.addItem(self.band)
        self.marks = pg.ScatterPlotItem(symbol="t", size=8, brush=pg.mkBrush(*SOURCE_COLOURS[STATUS["corrected"]]))
        self.addItem(self.marks)
        self.cursor = pg.InfiniteLine(pos=0, angle=90, pen=pg.mkPen(CURSOR_RGB, width=2))
        self.addItem(self.cursor)
        self.regions: list[pg.LinearRegionItem] = []
        # everything but the cursor is static while stepping: cached as device pixmaps, a cursor move repaints
        # its strip by blitting them instead of re-stroking curves and re-playing the axes
        for item in (self.error_curve.curve, self.wave_curve, self.band, self.marks,
                     *(a["item"] for a in self.getPlotItem().axes.values())):
            _cache(item)
        self.scene().sigMouseClicked.connect(self._clicked)

    def set_data(self, fit_error: np.ndarray, status: np.ndarray, edited: np.ndarray,
                 waveform: tuple[np.ndarray, np.ndarray] | None = None,
                 utterances: list[tuple[int, int, str]] = (), exclusions: np.ndarray | None = None) -> None:
        """Draw everything for one stream (frames on the x axis)."""
        n = len(status)
        err = np.nan_to_num(np.asarray(fit_error, float), nan=0.0)
        top = float(np.percentile(err, 99)) if err.any() else 1.0
        top = top if top > 0 else 1.0
        self.error_curve.setData(np.arange(n), np.minimum(err, 1.2 * top))   # the fit error in its own units
        self.band.setImage(status_rgba(status), autoLevels=False)
        self.band.setRect(0, -0.35 * top, n, 0.25 * top)
        frames = np.flatnonzero(edited)
        self.marks.setData(frames, np.full(len(frames), 1.3 * top))
        self.marks.setVisible(len(frames) > 0)  # an empty scatter still costs a paint per cursor move
        if waveform is not None:
            x, a = waveform
            peak = np.max(np.abs(a)) or 1.0
            self.wave_curve.setData(x, a / peak)
        self.wave_curve.setVisible(waveform is not None)
        for r in self.regions:
            self.removeItem(r)
        self.regions = []
        for start, end, _ in utterances:
            r = pg.LinearRegionItem((start, end), movable=False, brush=pg.mkBrush(*UTTERANCE_RGBA), pen=EDGE_PEN)
            _cache(r)
            self.addItem(r)
            self.regions.append(r)
        if exclusions is not None:
            for a, b in np.asarray(exclusions).reshape(-1, 2):
                r = pg.LinearRegionItem((a, b), movable=False, brush=pg.mkBrush(*EXCLUDED_RGBA), pen=EDGE_PEN)
                _cache(r)
                self.addItem(r)
                self.regions.append(r)
        self.setXRange(0, n, padding=0.01)
        self.setYRange(-0.4 * top, 1.4 * top, padding=0)

    def set_frame(self, frame: int) -> None:
        """Move the cursor."""
        self.cursor.setValue(frame)

    def _clicked(self, ev) -> None:
        if not self.sceneBoundingRect().contains(ev.scenePos()):
            return
        x = self.getPlotItem().vb.mapSceneToView(ev.scenePos()).x()
        self.frame_clicked.emit(int(round(x)))
