"""One camera's frame with its landmarks (draggable, lasso-selectable), mesh, epipolar curves, reprojections."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QPainterPath, QPen, QPixmap, QPolygonF
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from capture.animation import mesh_edges  # noqa: F401 (re-exported for the panels)
from capture.store import STATUS

# colour per provenance / status code (tracked, uncertain, failed, annotated, corrected, interpolated ...)
SOURCE_COLOURS = {
    STATUS["none"]: (160, 160, 160), STATUS["tracked"]: (80, 200, 120), STATUS["uncertain"]: (240, 200, 60),
    STATUS["failed"]: (230, 70, 60), STATUS["no_face"]: (120, 120, 120), STATUS["occluded"]: (150, 110, 200),
    STATUS["annotated"]: (70, 160, 250), STATUS["corrected"]: (250, 130, 220),
    STATUS["interpolated"]: (100, 220, 230),
}
SELECTED = (255, 255, 255)


class LandmarkItem(pg.GraphicsObject):
    """Landmarks (dots coloured by provenance) + mesh edges, painted as one item: the mesh is one path, the dots
    one drawPoints call per colour, so a frame step costs a few vectorised array copies and no item churn.
    Points are dragged with the mouse (a selected group moves together)."""

    DOT_PX = 7  # dot diameter on screen, whatever the zoom
    HIT_PX = 4.5  # grab radius on screen

    def __init__(self, view: StreamView) -> None:
        super().__init__()
        self.view = view
        self._drag: tuple[np.ndarray, np.ndarray, QPointF] | None = None
        self.pos_xy = np.zeros((0, 2))
        self._ok = np.zeros(0, bool)
        self._codes = np.zeros(0, np.uint8)
        self._selected: set[int] = set()
        self._mesh = QPainterPath()
        self._groups: list[tuple[tuple[int, int, int], np.ndarray]] = []
        self._rect = QRectF()
        self._pad = 8.0  # bounding-rect margin in item units, refreshed from the zoom
        self._mesh_pen = _cosmetic_pen(QColor(255, 255, 255, 90), 1)

    def set_points(self, xy: np.ndarray, codes: np.ndarray, edges: np.ndarray | None, selected: set[int]) -> None:
        """Redraw the points (NaN ones hidden) with colours by provenance, and the mesh between visible ones."""
        self.pos_xy = np.array(xy, float)  # a copy: dragging must not touch the session arrays
        self._ok = np.isfinite(self.pos_xy).all(axis=1)
        self._codes = np.asarray(codes)
        self._selected = set(selected)
        self._mesh = QPainterPath()
        if edges is not None and len(edges):
            e = edges[self._ok[edges[:, 0]] & self._ok[edges[:, 1]]]
            if len(e):
                seg = self.pos_xy[e.ravel()]
                self._mesh = pg.arrayToQPath(seg[:, 0], seg[:, 1], connect="pairs", finiteCheck=False)
        self._groups = self._colour_groups()
        self._update_rect()

    def _colour_groups(self) -> list[tuple[tuple[int, int, int], np.ndarray]]:
        """One (colour, points) pair per provenance code present, selected points last (drawn on top)."""
        key = np.where(self._ok, self._codes.astype(np.int16), -2)
        if self._selected:
            sel = np.fromiter(self._selected, int)
            sel = sel[(sel >= 0) & (sel < len(key))]
            key[sel[self._ok[sel]]] = -1
        groups = []
        for k in sorted(set(np.unique(key).tolist()) - {-2}, key=lambda v: (v == -1, v)):
            rgb = SELECTED if k == -1 else SOURCE_COLOURS.get(k, (200, 200, 200))
            groups.append((rgb, self.pos_xy[key == k]))
        return groups

    def _update_rect(self) -> None:
        """Bounds of the visible points, padded by a dot's radius on screen."""
        self.prepareGeometryChange()
        if not self._ok.any():
            self._rect = QRectF()
            return
        p = self.pos_xy[self._ok]
        lo, hi = p.min(axis=0) - self._pad, p.max(axis=0) + self._pad
        self._rect = QRectF(lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1])

    def viewTransformChanged(self) -> None:  # noqa: N802 - pyqtgraph hook (zoom / resize)
        super().viewTransformChanged()
        px = self.pixelLength(pg.Point(1, 0))
        if px:
            self._pad = (self.DOT_PX + 4) * px
            self._update_rect()

    def boundingRect(self) -> QRectF:  # noqa: N802 - Qt override
        return self._rect

    def paint(self, painter, *args) -> None:
        """The mesh as one path, then each dot as a pre-rendered stamp at its device position (constant size on
        screen whatever the zoom; a blit per point instead of stroking a circle)."""
        if not self._groups and self._mesh.isEmpty():
            return
        painter.setPen(self._mesh_pen)
        painter.setBrush(Qt.BrushStyle.NoBrush)
        painter.drawPath(self._mesh)
        tr = painter.transform()
        m = np.array([[tr.m11(), tr.m12()], [tr.m21(), tr.m22()]])
        dpr = painter.device().devicePixelRatioF() if painter.device() is not None else 1.0
        half = (self.DOT_PX + 2) / 2
        painter.save()
        painter.resetTransform()
        for colour, xy in self._groups:
            stamp = _dot_stamp(colour, self.DOT_PX, dpr)
            dev = xy @ m + [tr.dx() - half, tr.dy() - half]
            for x, y in dev.tolist():
                painter.drawPixmap(QPointF(x, y), stamp)
        painter.restore()

    def point_at(self, scene_pos) -> int | None:
        """Index of the landmark under a scene position (the nearest one where several overlap), if any."""
        p = self.mapFromScene(scene_pos)
        px = self.pixelLength(pg.Point(1, 0)) or 1.0
        if not self._ok.any():
            return None
        d = np.linalg.norm(self.pos_xy - [p.x(), p.y()], axis=1) / px
        d[~self._ok] = np.inf
        i = int(np.argmin(d))
        return i if d[i] <= self.HIT_PX else None

    def mouseDragEvent(self, ev) -> None:  # noqa: N802 - pyqtgraph override
        if ev.button() != Qt.MouseButton.LeftButton:
            ev.ignore()
            return
        if ev.isStart():
            idx = self.point_at(ev.buttonDownScenePos())
            if idx is None:
                ev.ignore()
                return
            group = sorted(self.view.selected) if idx in self.view.selected else [idx]
            if idx not in self.view.selected:
                self.view.set_selection({idx})
            start = self.mapFromScene(ev.buttonDownScenePos())
            self._drag = (np.asarray(group), self.pos_xy[group].copy(), start)
        elif self._drag is None:
            ev.ignore()
            return
        group, origin, start = self._drag
        p = self.mapFromScene(ev.scenePos())
        delta = np.array([p.x() - start.x(), p.y() - start.y()])
        moved = origin + delta
        self.pos_xy[group] = moved
        self.view.preview_move(group, moved)
        if ev.isFinish():
            self._drag = None
            self.view.points_moved.emit(self.view.camera, group.tolist(), moved)
        ev.accept()


def _cosmetic_pen(colour: QColor, width_px: float) -> QPen:
    """A pen whose width is in screen pixels, whatever the zoom."""
    pen = QPen(colour)
    pen.setWidthF(width_px)
    pen.setCosmetic(True)
    return pen


_STAMPS: dict[tuple[tuple[int, int, int], int, float], QPixmap] = {}


def _dot_stamp(rgb: tuple[int, int, int], size_px: int, dpr: float) -> QPixmap:
    """A dot of `size_px` with a 1 px dark ring, antialiased, drawn once per colour and reused for every point."""
    key = (tuple(rgb), size_px, dpr)
    pix = _STAMPS.get(key)
    if pix is None:
        full = size_px + 2
        pix = QPixmap(round(full * dpr), round(full * dpr))
        pix.setDevicePixelRatio(dpr)
        pix.fill(Qt.GlobalColor.transparent)
        p = QPainter(pix)
        p.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        p.setPen(QPen(QColor(20, 20, 20), 1.0))
        p.setBrush(QColor(*rgb))
        p.drawEllipse(QRectF(0.5, 0.5, full - 1, full - 1))
        p.end()
        _STAMPS[key] = pix
    return pix


class FrameImage(pg.ImageItem):
    """An ImageItem that shows BGRA uint8 frames (a decoder's native 32-bit layout) as a QImage.Format_RGB32
    wrapping the array: no per-frame colour conversion, and Qt's raster painter draws RGB32 without converting."""

    def render(self) -> None:
        img = self.image
        if img is None or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 4 or self.axisOrder != "row-major":
            super().render()
            return
        h, w = img.shape[:2]
        buf, stride = _row_buffer(img)
        self._qimage_buf = buf  # the QImage borrows this memory: keep it alive with the QImage
        self.qimage = QImage(buf, w, h, stride, QImage.Format.Format_RGB32)
        self._renderRequired = False
        self._unrenderable = False


class LassoViewBox(pg.ViewBox):
    """A ViewBox where Shift+drag draws a lasso that selects the landmarks inside it."""

    def __init__(self, view: StreamView) -> None:
        super().__init__(lockAspect=True, invertY=True)
        self.view = view
        self._path: list[QPointF] = []
        self.lasso = pg.PlotCurveItem(pen=pg.mkPen((255, 255, 255), width=1, style=Qt.PenStyle.DashLine))
        self.addItem(self.lasso, ignoreBounds=True)

    def mouseDragEvent(self, ev, axis=None) -> None:  # noqa: N802 - pyqtgraph override
        if ev.button() == Qt.MouseButton.LeftButton and ev.modifiers() & Qt.KeyboardModifier.ShiftModifier:
            p = self.mapSceneToView(ev.scenePos())
            if ev.isStart():
                self._path = [self.mapSceneToView(ev.buttonDownScenePos())]
            self._path.append(p)
            xs = [q.x() for q in self._path] + [self._path[0].x()]
            ys = [q.y() for q in self._path] + [self._path[0].y()]
            self.lasso.setData(xs, ys)
            if ev.isFinish():
                self.view.select_in_polygon(np.column_stack([xs, ys]))
                self.lasso.setData([], [])
            ev.accept()
            return
        super().mouseDragEvent(ev, axis)


def _row_buffer(img: np.ndarray) -> tuple[object, int]:
    """(buffer, bytes per row) holding `img`'s rows: the decoder's own padded plane when `img` is a view of it
    (no copy), else `img` itself or a contiguous copy."""
    if img.flags.c_contiguous:
        return img, img.strides[0]
    base = img.base
    while isinstance(base, np.ndarray):  # ImageItem keeps a view of the decoder's array: walk to the buffer
        base = base.base
    if img.strides[1:] == (4, 1) and base is not None:
        try:
            flat = np.frombuffer(base, np.uint8)
        except (TypeError, ValueError):
            flat = None
        if (flat is not None and flat.ctypes.data == img.ctypes.data
                and flat.size >= img.strides[0] * (img.shape[0] - 1) + 4 * img.shape[1]):
            return base, img.strides[0]
    buf = np.ascontiguousarray(img)
    return buf, buf.strides[0]


class StreamView(QWidget):
    """A camera's frame, landmarks and overlays; emits points_moved(camera, indices, xy) on drag release."""

    points_moved = Signal(str, list, object)
    selection_changed = Signal(str, object)
    clicked_point = Signal(str, int)
    maximise_requested = Signal(str)

    def __init__(self, camera: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.camera = camera
        self.selected: set[int] = set()
        self.edges: np.ndarray | None = None
        self.codes = np.zeros(0, np.uint8)
        self.title = QLabel(camera, self)  # placed by hand (not in the layout): a new text never re-lays out
        self.title.setToolTip("Double-click to maximise / restore this view")
        self.title.setAutoFillBackground(True)  # opaque: a text change repaints only the label
        self._title_h = self.title.sizeHint().height()
        lay = QVBoxLayout(self)
        lay.setContentsMargins(1, 2 + self._title_h, 1, 1)
        self.canvas = pg.GraphicsLayoutWidget()
        self.box = LassoViewBox(self)
        self.canvas.addItem(self.box)
        self.image = FrameImage(axisOrder="row-major")
        self.box.addItem(self.image)
        self.landmarks = LandmarkItem(self)
        self.box.addItem(self.landmarks, ignoreBounds=True)  # the frame sets the zoom, not the (maybe absent) points
        self.epipolar = pg.PlotCurveItem(pen=pg.mkPen((255, 200, 0), width=1), connect="finite")
        self.reprojected = pg.ScatterPlotItem(symbol="+", size=9, pen=pg.mkPen((0, 230, 255), width=1),
                                              brush=None)
        self.box.addItem(self.epipolar, ignoreBounds=True)
        self.box.addItem(self.reprojected, ignoreBounds=True)
        self._set_cross_visible(False)
        lay.addWidget(self.canvas)

    def resizeEvent(self, ev) -> None:  # noqa: N802 - Qt override
        """Keep the hand-placed title across the top; a fixed size means setText never asks for a layout."""
        super().resizeEvent(ev)
        self.title.setGeometry(1, 1, max(1, self.width() - 2), self._title_h)
        self.title.setFixedSize(max(1, self.width() - 2), self._title_h)

    def mouseDoubleClickEvent(self, ev) -> None:  # noqa: N802 - Qt override
        self.maximise_requested.emit(self.camera)

    def show(self, image: np.ndarray | None, xy: np.ndarray, codes: np.ndarray, status_text: str) -> None:
        """Draw a frame (BGRA or RGB uint8, or None to keep the picture), its landmarks by provenance, a status line."""
        if image is not None:
            # uint8 with no levels goes straight to a QImage (BGRA: wrapped as RGB32, no conversion at all)
            first = self.image.image is None
            self.image.setImage(image, autoLevels=False, levels=None)
            if first:
                self.box.autoRange(padding=0.02)
        self.codes = codes
        self.landmarks.set_points(xy, codes, self.edges, self.selected)
        text = f"{self.camera} — {status_text}"
        if text != self.title.text():
            self.title.setText(text)

    def preview_move(self, group: np.ndarray, moved: np.ndarray) -> None:
        """Redraw during a drag (nothing is saved until release)."""
        xy = self.landmarks.pos_xy.copy()
        xy[group] = moved
        self.landmarks.set_points(xy, self.codes, self.edges, self.selected)

    def set_selection(self, indices: set[int]) -> None:
        """Select landmarks (drawn white) and tell listeners."""
        self.selected = set(int(i) for i in indices)
        self.landmarks.set_points(self.landmarks.pos_xy, self.codes, self.edges, self.selected)
        self.selection_changed.emit(self.camera, sorted(self.selected))

    def select_in_polygon(self, poly_xy: np.ndarray) -> None:
        """Select the landmarks inside a polygon in image coordinates (lasso)."""
        poly = QPolygonF([QPointF(float(x), float(y)) for x, y in poly_xy])
        inside = {i for i, (x, y) in enumerate(self.landmarks.pos_xy)
                  if np.isfinite(x) and poly.containsPoint(QPointF(x, y), Qt.FillRule.OddEvenFill)}
        self.set_selection(inside)

    def show_cross_view(self, curves: list[np.ndarray], reprojected: np.ndarray | None) -> None:
        """Epipolar curves (each K x 2, joined with NaN breaks) and reprojected points from the other views."""
        if not curves and (reprojected is None or not len(reprojected)):
            if self._cross_shown:  # clearing what is already clear would still cost two item updates per step
                self.epipolar.setData([], [])
                self.reprojected.setData([])
                self._set_cross_visible(False)
            return
        self._set_cross_visible(True)
        if curves:
            joined = np.concatenate([np.vstack([c, [[np.nan, np.nan]]]) for c in curves if len(c)] or
                                    [np.zeros((0, 2))])
            self.epipolar.setData(joined[:, 0], joined[:, 1], connect="finite")
        else:
            self.epipolar.setData([], [])
        if reprojected is not None and len(reprojected):
            ok = np.isfinite(reprojected).all(axis=1)
            self.reprojected.setData(pos=reprojected[ok])
        else:
            self.reprojected.setData([])

    def _set_cross_visible(self, on: bool) -> None:
        """Hide the cross-view overlays while empty (an empty scatter still paints on every frame step)."""
        self._cross_shown = on
        self.epipolar.setVisible(on)
        self.reprojected.setVisible(on)

    def view_range(self) -> list[list[float]]:
        """Current zoom (x range, y range) in image pixels."""
        return [list(r) for r in self.box.viewRange()]

    def set_view_range(self, rng: list[list[float]]) -> None:
        """Restore a zoom."""
        self.box.setRange(xRange=rng[0], yRange=rng[1], padding=0)
