"""Calibration panel: run / re-solve the rig, per camera a strip of candidate views with corners and
verdicts, per-view error bars, a coverage heat-map, include/exclude (undoable), an epipolar check per pair,
and the results table."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QObject, QSize, Qt, Signal
from PySide6.QtGui import QIcon, QImage, QPixmap, QUndoCommand
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.gui.panels.base import PanelBase
from app.gui.widgets.legend import swatch

THUMBS = 48  # candidate views shown per camera (spread over the clip)
COLOURS = {"": (60, 200, 60), "unselected": (160, 160, 160), "excluded": (200, 120, 0)}


def strip_key_html() -> str:
    """Rich text: the colour of a thumbnail's corners for each verdict."""
    names = {"": "used in the solve", "unselected": "not selected (enough views)", "excluded": "excluded by hand"}
    items = [(rgb, names[k]) for k, rgb in COLOURS.items()] + [((220, 40, 40), "rejected (blur, glare, outlier…)")]
    return "&nbsp;&nbsp; ".join(swatch(f"rgb{rgb}", text, "●") for rgb, text in items)


def with_sigma(value: float, sigma: float | None, digits: int) -> str:
    """'value ±σ' (σ left out when the solve did not estimate it)."""
    text = f"{value:.{digits}f}"
    return text if sigma is None or not np.isfinite(sigma) else f"{text} ±{sigma:.{digits}f}"


def notes_text(pairs: dict, warnings: list[str]) -> str:
    """Each pair's baseline and rotation with σ, then the solve's warnings (coverage gaps included)."""
    lines = [f"pair {k}: baseline {with_sigma(float(np.linalg.norm(p.T)), p.baseline_std_mm, 2)} mm, rotation "
             f"σ {p.rotation_std_deg:.3f} deg" for k, p in sorted(pairs.items())]
    return "\n".join(lines + [f"⚠ {w}" for w in warnings])


class ExcludeCommand(QUndoCommand):
    """Include or exclude one view: one journalled edit (on disk before the strip shows it), then applied to
    the store; undo journals the camera's previous list. A re-solve leaves the excluded views out."""

    def __init__(self, panel: Panel, camera: str, frame: int, exclude: bool) -> None:
        super().__init__(f"{'exclude' if exclude else 'include'} {camera} frame {frame}")
        self.panel, self.camera = panel, camera
        self.old = sorted(panel.excluded(camera))
        self.new = sorted(set(self.old) | {int(frame)} if exclude else set(self.old) - {int(frame)})

    def _apply(self, frames: list[int]) -> None:
        from app.jobs.calibrate import set_excluded

        set_excluded(self.panel.window_.project, self.camera, frames)
        self.panel.refresh_strip()

    def redo(self) -> None:
        self._apply(self.new)

    def undo(self) -> None:
        self._apply(self.old)


class ThumbLoader(QObject):
    """Decodes calibration views on one worker thread (one cached reader per stream, used only there) and
    hands the grey frames back to the GUI thread through `ready`."""

    ready = Signal(str, str, int, object)   # request tag, camera, view index, grey image (None: unreadable)

    def __init__(self, parent: QObject) -> None:
        super().__init__(parent)
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="calib-thumbs")
        self.readers: dict[str, object] = {}
        self.lock = threading.Lock()

    def reader(self, path: str):
        """The one VideoReader of a footage file (opened, and its packets indexed, on first use)."""
        from capture.media import VideoReader

        if path not in self.readers:
            self.readers[path] = VideoReader(path)
        return self.readers[path]

    def grey(self, src, local: int) -> np.ndarray | None:
        """Grey frame `local` of a calibration source (video or image folder); None when it cannot be read."""
        from app.jobs.calibrate import read_image

        try:
            with self.lock:
                if src.video is not None:
                    return cv2.cvtColor(self.reader(str(src.video)).frame(local), cv2.COLOR_BGR2GRAY)
                return read_image(src.images[local])
        except Exception:  # noqa: BLE001 - footage moved or cut short: no picture, nothing else breaks
            return None

    def load(self, tag: str, camera: str, src, jobs: list[tuple[int, int]]) -> None:
        """Decode (view index, local frame) pairs in the background, each reported through `ready`."""
        def work() -> None:
            for k, local in jobs:
                self.ready.emit(tag, camera, k, self.grey(src, local))
        self.pool.submit(work)

    def wait(self) -> None:
        """Block until every queued decode has been reported (tests and screenshots)."""
        self.pool.submit(lambda: None).result()

    def close(self) -> None:
        """Finish queued decodes and release every reader."""
        self.wait()
        with self.lock:
            for r in self.readers.values():
                r.close()
            self.readers = {}


class Panel(PanelBase):
    """The Calibration panel."""

    title = "Calibration"
    HELP = ("<p><b>Strip</b>: candidate views of the chosen camera (at most 48, spread over the clip), each "
            "caption the verdict and, for a used view, its reprojection RMS in px. Corner colours: "
            + strip_key_html() + ".</p>"
            "<p><b>Per-view reprojection RMS</b> (green bars): px, one bar per view used in the solve.</p>"
            "<p><b>Corner coverage</b>: how many detected corners of the used views fall in each 16 × 16 px "
            "cell of the image (axes in cells, colour bar in corners per cell); empty corners and edges leave "
            "the distortion unconstrained there.</p>"
            "<p><b>Epipolar check</b>: the first frame both cameras of the pair used, axes in px. Red dots are "
            "the board corners found in each view; click one in the left view (yellow +) and its epipolar "
            "curve appears in the right view in yellow — with a good calibration it runs through the same "
            "corner. It is a curve, not a line, because lens distortion is included.</p>"
            "<p><b>Table</b>: fx, fy, cx, cy in px and k1 (unitless) with ±1σ where the solve estimated it, "
            "the camera's RMS in px, and how many views it used and rejected. Excluding a view (X) is undoable "
            "and saved at once; Re-solve to apply it.</p>")

    def __init__(self, window) -> None:
        super().__init__(window)
        self.cameras: dict = {}
        self.pairs: dict = {}
        self.result = None                        # calibrate.load(): the read model this panel draws
        self.views = None
        self._frame_cache: dict[tuple[str, int], np.ndarray] = {}
        self._sources: dict | None = None          # calibration footage per camera, read once per project
        self._items: dict[int, QListWidgetItem] = {}
        self._generation = 0                      # bumps on every request: late pictures are dropped
        self._strip_tag = self._pair_tag = ""
        self.loader = ThumbLoader(self)
        self.loader.ready.connect(self._picture_ready)
        lay = QVBoxLayout(self)
        bar = QHBoxLayout()
        self.calibrate_btn = QPushButton("Calibrate")
        self.calibrate_btn.setToolTip("Detect the board in every camera's footage and solve the rig (Ctrl+K)")
        self.calibrate_btn.setShortcut("Ctrl+K")
        self.resolve_btn = QPushButton("Re-solve")
        self.resolve_btn.setToolTip("Solve again from the stored detections, honouring excluded views")
        self.exclude_btn = QPushButton("Exclude view")
        self.exclude_btn.setShortcut("X")
        self.camera_box = QComboBox()
        self.pair_box = QComboBox()
        for w in (self.calibrate_btn, self.resolve_btn, QLabel("camera"), self.camera_box, self.exclude_btn,
                  QLabel("pair"), self.pair_box):
            bar.addWidget(w)
        bar.addStretch(1)
        lay.addLayout(bar)

        self.strip = QListWidget()
        self.strip.setViewMode(QListWidget.IconMode)
        self.strip.setFlow(QListWidget.LeftToRight)
        self.strip.setWrapping(False)
        self.strip.setIconSize(QSize(72, 128))
        self.strip.setFixedHeight(190)
        lay.addWidget(self.strip)
        self.strip_key = QLabel("corners in the thumbnails: " + strip_key_html())
        self.strip_key.setToolTip("Each thumbnail is a candidate view; its caption says the verdict and, for a "
                                  "used view, its reprojection RMS")
        lay.addWidget(self.strip_key)

        split = QSplitter(Qt.Horizontal)
        self.error_plot = pg.PlotWidget(title="per-view reprojection RMS")
        self.error_plot.setLabel("bottom", "used view (in solve order)")
        self.error_plot.setLabel("left", "RMS", units="px")
        self.error_plot.getAxis("left").enableAutoSIPrefix(False)   # px, never "mpx"
        self.error_bars = pg.BarGraphItem(x=[], height=[], width=0.8, brush="g")
        self.error_plot.addItem(self.error_bars)
        self.coverage_plot = pg.PlotWidget(title="corner coverage")
        self.coverage_plot.invertY(True)
        self.coverage_plot.setAspectLocked(True)
        self.coverage_plot.setLabel("bottom", "image x (16 px cells)")
        self.coverage_plot.setLabel("left", "image y (16 px cells)")
        self.coverage = pg.ImageItem()
        self.coverage_plot.addItem(self.coverage)
        self.coverage_bar = pg.ColorBarItem(values=(0, 1), colorMap=pg.colormap.get("viridis"),
                                            label="corners per 16 × 16 px cell", interactive=False)
        self.coverage_bar.setImageItem(self.coverage, insert_in=self.coverage_plot.getPlotItem())
        epi = QWidget()
        ev = QVBoxLayout(epi)
        ev.setContentsMargins(0, 0, 0, 0)
        el = QHBoxLayout()
        self.epi_views = []
        for side in ("first camera of the pair: click a point", "second camera: its epipolar curve"):
            pw = pg.PlotWidget(title=side)
            pw.invertY(True)
            pw.setAspectLocked(True)
            pw.setLabel("bottom", "image x", units="px")
            pw.setLabel("left", "image y", units="px")
            pw.addLegend(offset=(-5, 5), labelTextSize="8pt")   # top right: the picture sits in the middle
            img = pg.ImageItem()
            pw.addItem(img)
            pts = pg.ScatterPlotItem(size=6, brush="r", name="board corners (this view)")
            pw.addItem(pts)
            el.addWidget(pw)
            self.epi_views.append((pw, img, pts))
        self.epi_click = pg.ScatterPlotItem(size=12, symbol="+", pen=pg.mkPen("y", width=2), name="clicked point")
        self.epi_views[0][0].addItem(self.epi_click)
        self.epi_curve = pg.PlotDataItem(pen=pg.mkPen("y", width=2), name="epipolar curve of the click")
        self.epi_views[1][0].addItem(self.epi_curve)
        ev.addLayout(el, 1)
        self.epi_hint = QLabel("Pick a pair, then click a corner in the left view: a good calibration puts its "
                               "yellow curve through the same corner (red dot) in the right view.")
        self.epi_hint.setWordWrap(True)
        ev.addWidget(self.epi_hint)
        self.epi_views[0][0].scene().sigMouseClicked.connect(self._epi_click)
        for w in (self.error_plot, self.coverage_plot, epi):
            split.addWidget(w)
        lay.addWidget(split, 1)
        self.table = QTableWidget(0, 9)
        self.table.setHorizontalHeaderLabels(["camera", "fx", "fy", "cx", "cy", "k1", "rms px", "used",
                                              "rejected"])
        self.table.setMaximumHeight(200)
        lay.addWidget(self.table)
        self.notes = QLabel()  # pairs' baselines with σ, and what the solve could not pin down
        self.notes.setWordWrap(True)
        self.notes.setTextInteractionFlags(Qt.TextSelectableByMouse)
        lay.addWidget(self.notes)

        self.calibrate_btn.clicked.connect(lambda: self.run(reuse=False))
        self.resolve_btn.clicked.connect(lambda: self.run(reuse=True))
        self.exclude_btn.clicked.connect(self.toggle_selected)
        self.camera_box.currentTextChanged.connect(lambda _: self.refresh_strip())
        self.pair_box.currentTextChanged.connect(lambda _: self.show_pair())

    # -- project and results --------------------------------------------------------------------
    def set_project(self, project) -> None:
        """Load the stored calibration (if any) of a newly opened project."""
        self._generation += 1
        self.loader.close()
        self._frame_cache.clear()
        self._sources = None
        self.camera_box.blockSignals(True)
        self.camera_box.clear()
        if project is not None:
            self.camera_box.addItems(project.config.rig.camera_names())
        self.camera_box.blockSignals(False)
        self.load_results()

    def load_results(self) -> None:
        """Read cameras, pairs and the table through the stage's load() (app/jobs/calibrate.py)."""
        from app.jobs import calibrate

        project = self.window_.project
        self.result = calibrate.load(project) if project is not None else None
        rig = self.result.rig(project) if self.result is not None else {}
        self.cameras, self.pairs = rig.get("cameras", {}), rig.get("pairs", {})
        stats, std, warnings = rig.get("stats", {}), rig.get("std", {}), rig.get("warnings", [])
        self.table.setRowCount(len(self.cameras))
        for r, (name, cam) in enumerate(self.cameras.items()):
            views = self._views(name)
            rejected = sum(1 for v in (views.reasons if views else []) if v not in ("", "unselected"))
            sd = std.get(name, {})
            vals = [name] + [with_sigma(v, sd.get(k), digits) for v, k, digits in (
                (cam.K[0, 0], "fx", 2), (cam.K[1, 1], "fy", 2), (cam.K[0, 2], "cx", 2), (cam.K[1, 2], "cy", 2),
                (cam.dist[0], "k1", 4))] + [f"{stats.get(name, {}).get('rms_px', float('nan')):.3f}",
                                            str(stats.get(name, {}).get("views_used", 0)), str(rejected)]
            for c, v in enumerate(vals):
                self.table.setItem(r, c, QTableWidgetItem(v))
        self.notes.setText(notes_text(self.pairs, warnings))
        self.pair_box.blockSignals(True)
        self.pair_box.clear()
        self.pair_box.addItems(sorted(self.pairs))
        self.pair_box.blockSignals(False)
        self.refresh_strip()
        self.show_pair()

    def _views(self, camera: str):
        """Stored per-view record of a camera (None when absent)."""
        from app.jobs.calibrate import stored_views

        return stored_views(self.window_.project, camera) if self.window_.project is not None else None

    def run(self, reuse: bool) -> None:
        """Calibrate (or re-solve) in the background; results reload when done."""
        from app.gui.commands import RunStageCommand

        self.window_.start_stage(RunStageCommand("calibrate", overrides={"reuse_detections": reuse}),
                                 on_done=lambda _r: self.load_results())

    # -- strip, errors, coverage ----------------------------------------------------------------
    def excluded(self, camera: str) -> set[int]:
        """Common frames of a camera excluded by hand (journalled edits over project.toml's list)."""
        from app.jobs.calibrate import excluded_views

        project = self.window_.project
        return set() if project is None else excluded_views(project, camera)

    def refresh_strip(self) -> None:
        """Redraw the candidate strip, error bars and coverage of the current camera."""
        cam = self.camera_box.currentText()
        self._generation += 1
        self.strip.clear()
        self._items = {}
        self.views = self._views(cam) if cam else None
        v = self.views
        if v is None:
            self.error_bars.setOpts(x=[], height=[])
            self.coverage.clear()
            return
        excluded = self.excluded(cam)
        idx = np.unique(np.linspace(0, len(v.names) - 1, min(THUMBS, len(v.names))).astype(int))
        wanted = []
        for k in idx:
            reason = "excluded" if int(v.frames[k]) in excluded else v.reasons[k]
            label = f"{v.names[k]}\n{reason or 'used'}"
            if not reason and np.isfinite(v.rms_px[k]):
                label += f" {v.rms_px[k]:.2f}px"
            img = self._frame_cache.get((cam, int(k)))
            item = QListWidgetItem(QIcon() if img is None else self._thumb(img, v.corners[k], reason), label)
            item.setData(Qt.UserRole, int(k))
            item.setData(Qt.UserRole + 1, reason)
            self.strip.addItem(item)
            self._items[int(k)] = item
            if img is None:
                wanted.append(int(k))
        src = self._source(cam)
        if wanted and src is not None:   # decoded off the GUI thread; each arrives through _thumb_ready
            self._strip_tag = f"strip:{self._generation}"
            self.loader.load(self._strip_tag, cam, src, [(k, int(v.frames[k]) - src.offset) for k in wanted])
        used = np.nonzero(v.used)[0]
        self.error_bars.setOpts(x=np.arange(len(used)), height=np.nan_to_num(v.rms_px[used]), width=0.8)
        cover = self.coverage_map(cam)
        self.coverage.setImage(cover, autoLevels=False)
        self.coverage_bar.setLevels((0.0, float(max(cover.max(), 1.0))))

    def coverage_map(self, camera: str, cell_px: int = 16) -> np.ndarray:
        """The used views' corner counts over the image (calibrate.Result.coverage), empty without a solve."""
        cover = None if self.result is None else self.result.coverage(self.window_.project, camera, cell_px)
        return np.zeros((1, 1)) if cover is None else cover

    def _source(self, camera: str):
        """The calibration footage of a camera (None without one); the project's list is read once."""
        if self._sources is None:
            from app.jobs.calibrate import project_sources

            try:
                self._sources = {s.name: s for s in project_sources(self.window_.project)}
            except Exception:  # noqa: BLE001 - no footage (or moved): no thumbnails, nothing else breaks
                self._sources = {}
        return self._sources.get(camera)

    def _request(self, tag: str, camera: str, views, k: int) -> np.ndarray | None:
        """View k of a camera from the cache, else None and its decode queued (arrives in _picture_ready)."""
        img = self._frame_cache.get((camera, k))
        src = self._source(camera)
        if img is None and src is not None:
            self.loader.load(tag, camera, src, [(k, int(views.frames[k]) - src.offset)])
        return img

    def _picture_ready(self, tag: str, camera: str, k: int, img) -> None:
        """A decoded view from the loader (GUI thread): cache it, draw it where it is still wanted."""
        if img is None:
            return
        self._frame_cache[(camera, k)] = img
        item = self._items.get(k)
        if tag == self._strip_tag and item is not None and self.views is not None:
            item.setIcon(self._thumb(img, self.views.corners[k], item.data(Qt.UserRole + 1) or ""))
        elif self._pair_tag and tag.startswith(self._pair_tag + ":"):
            self.epi_views[int(tag.rsplit(":", 1)[1])][1].setImage(img.T, autoLevels=True)

    def wait_thumbnails(self) -> None:
        """Block until the strip's thumbnails are decoded and drawn (tests and screenshots)."""
        from PySide6.QtCore import QCoreApplication

        self.loader.wait()
        QCoreApplication.processEvents()

    @staticmethod
    def _thumb(img: np.ndarray, corners: np.ndarray, reason: str) -> QIcon:
        """A small picture of a view with its corners drawn in the verdict's colour."""
        rgb = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        colour = COLOURS.get(reason, (220, 40, 40))
        for x, y in corners[np.isfinite(corners).all(axis=1)]:
            cv2.circle(rgb, (int(x), int(y)), max(2, img.shape[0] // 150), colour, -1)
        scale = 128 / rgb.shape[0]
        small = np.ascontiguousarray(cv2.resize(rgb, (max(1, int(rgb.shape[1] * scale)), 128)))
        q = QImage(small.data, small.shape[1], small.shape[0], 3 * small.shape[1], QImage.Format_RGB888)
        return QIcon(QPixmap.fromImage(q.copy()))

    def toggle_selected(self) -> None:
        """Exclude the selected view (or include it again when already excluded); undoable."""
        item = self.strip.currentItem()
        cam = self.camera_box.currentText()
        if item is None or self.views is None:
            self.window_.status("Select a view in the strip first.")
            return
        frame = int(self.views.frames[int(item.data(Qt.UserRole))])
        try:
            self.window_.undo_stack.push(ExcludeCommand(self, cam, frame, frame not in self.excluded(cam)))
        except Exception as e:  # noqa: BLE001 - e.g. the store is locked: the journal keeps the edit for the next open
            self.window_.show_error(e)
            return
        self.window_.status("Saved. Re-solve to apply the change.")

    # -- epipolar check -------------------------------------------------------------------------
    def show_pair(self) -> None:
        """Show the pair's two views at the first frame both used."""
        key = self.pair_box.currentText()
        a, b = key.split("-", 1) if key in self.pairs else ("", "")
        va, vb = (self._views(a), self._views(b)) if key in self.pairs else (None, None)
        self.epi_click.setData([], [])
        self.epi_curve.setData([], [])
        if va is None or vb is None:      # no pair (or a closed project): nothing of an earlier one stays
            for _pw, img_item, pts in self.epi_views:
                img_item.clear()
                pts.setData([], [])
            return
        both = np.nonzero(np.asarray(va.used, bool) & np.asarray(vb.used, bool))[0]
        k = int(both[0]) if len(both) else 0
        self._generation += 1
        self._pair_tag = f"pair:{self._generation}"
        for side, ((pw, img_item, pts), cam, v) in enumerate(zip(self.epi_views, (a, b), (va, vb))):
            img_item.clear()
            img = self._request(f"{self._pair_tag}:{side}", cam, v, k)
            if img is not None:
                img_item.setImage(img.T, autoLevels=True)
            c = v.corners[k]
            pts.setData(c[:, 0], c[:, 1])
            pw.setTitle(f"{cam}, {v.names[k]}")
        self.epi_click.setData([], [])
        self.epi_curve.setData([], [])

    def _epi_click(self, event) -> None:
        """Mouse click in view a -> its epipolar curve in view b."""
        pw = self.epi_views[0][0]
        p = pw.plotItem.vb.mapSceneToView(event.scenePos())
        self.epipolar_at(float(p.x()), float(p.y()))

    def epipolar_at(self, x: float, y: float, depths_mm: tuple[float, float] = (200.0, 20000.0)) -> np.ndarray:
        """The epipolar curve (K x 2 px) in camera b of pixel (x, y) of camera a, distortion included."""
        from geometry.epipolar import epipolar_curve

        a, b = self.pair_box.currentText().split("-", 1)
        uv = epipolar_curve(self.cameras[a], self.cameras[b], np.array([x, y]), depths_mm, 200)
        self.epi_click.setData([x], [y])
        self.epi_curve.setData(uv[:, 0], uv[:, 1])
        return uv
