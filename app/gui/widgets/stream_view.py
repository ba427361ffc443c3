"""One camera's frame with its landmarks (draggable, lasso-selectable), mesh, epipolar curves, reprojections."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF, Qt, Signal
from PySide6.QtGui import QPolygonF
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from capture.store import STATUS

# colour per provenance / status code (tracked, uncertain, failed, annotated, corrected, interpolated ...)
SOURCE_COLOURS = {
    STATUS["none"]: (160, 160, 160), STATUS["tracked"]: (80, 200, 120), STATUS["uncertain"]: (240, 200, 60),
    STATUS["failed"]: (230, 70, 60), STATUS["no_face"]: (120, 120, 120), STATUS["occluded"]: (150, 110, 200),
    STATUS["annotated"]: (70, 160, 250), STATUS["corrected"]: (250, 130, 220),
    STATUS["interpolated"]: (100, 220, 230),
}
SELECTED = (255, 255, 255)
_BRUSHES: dict[int, object] = {}


def brush_for(code: int, selected: bool = False):
    """One shared QBrush per colour, so pyqtgraph renders each symbol once (not once per point)."""
    key = -1 if selected else int(code)
    if key not in _BRUSHES:
        _BRUSHES[key] = pg.mkBrush(*(SELECTED if selected else SOURCE_COLOURS.get(key, (200, 200, 200))))
    return _BRUSHES[key]


def mesh_edges(triangles: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) of a triangulation (K, 3)."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


class LandmarkItem(pg.GraphItem):
    """Landmarks + mesh edges; points are dragged with the mouse (a selected group moves together)."""

    def __init__(self, view: StreamView) -> None:
        super().__init__()
        self.view = view
        self._drag: tuple[np.ndarray, np.ndarray, QPointF] | None = None
        self.pos_xy = np.zeros((0, 2))
        self._pen = pg.mkPen((255, 255, 255, 90), width=1)
        self._symbol_pen = pg.mkPen((20, 20, 20), width=1)

    def set_points(self, xy: np.ndarray, codes: np.ndarray, edges: np.ndarray | None, selected: set[int]) -> None:
        """Redraw the points (NaN ones hidden) with colours by provenance."""
        self.pos_xy = np.array(xy, float)  # a copy: dragging must not touch the session arrays
        ok = np.isfinite(self.pos_xy).all(axis=1)
        pos = np.where(ok[:, None], self.pos_xy, -1e6)
        brushes = [brush_for(c, i in selected) for i, c in enumerate(codes)]
        adj = None
        if edges is not None and len(edges):
            keep = ok[edges[:, 0]] & ok[edges[:, 1]]
            adj = edges[keep]
        self.setData(pos=pos, adj=adj, size=7, symbol="o", brush=brushes, pxMode=True, pen=self._pen,
                     symbolPen=self._symbol_pen)

    def point_at(self, scene_pos) -> int | None:
        """Index of the landmark under a scene position (the nearest one where several overlap), if any."""
        p = self.mapFromScene(scene_pos)
        pts = self.scatter.pointsAt(p)
        if not len(pts):
            return None
        idx = np.array([int(q.index()) for q in pts])
        d = np.linalg.norm(self.pos_xy[idx] - [p.x(), p.y()], axis=1)
        return int(idx[np.argmin(d)])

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
        lay = QVBoxLayout(self)
        lay.setContentsMargins(1, 1, 1, 1)
        self.title = QLabel(camera)
        self.title.setToolTip("Double-click to maximise / restore this view")
        lay.addWidget(self.title)
        self.canvas = pg.GraphicsLayoutWidget()
        self.box = LassoViewBox(self)
        self.canvas.addItem(self.box)
        self.image = pg.ImageItem(axisOrder="row-major")
        self.box.addItem(self.image)
        self.landmarks = LandmarkItem(self)
        self.box.addItem(self.landmarks, ignoreBounds=True)  # the frame sets the zoom, not the (maybe absent) points
        self.epipolar = pg.PlotCurveItem(pen=pg.mkPen((255, 200, 0), width=1), connect="finite")
        self.reprojected = pg.ScatterPlotItem(symbol="+", size=9, pen=pg.mkPen((0, 230, 255), width=1),
                                              brush=None)
        self.box.addItem(self.epipolar, ignoreBounds=True)
        self.box.addItem(self.reprojected, ignoreBounds=True)
        lay.addWidget(self.canvas)

    def mouseDoubleClickEvent(self, ev) -> None:  # noqa: N802 - Qt override
        self.maximise_requested.emit(self.camera)

    def show(self, image: np.ndarray | None, xy: np.ndarray, codes: np.ndarray, status_text: str) -> None:
        """Draw a frame (RGB uint8, or None to keep the picture), its landmarks by provenance, and a status line."""
        if image is not None:
            # uint8 RGB with no levels goes straight to a QImage (no per-frame rescale)
            first = self.image.image is None
            self.image.setImage(image, autoLevels=False, levels=None)
            if first:
                self.box.autoRange(padding=0.02)
        self.codes = codes
        self.landmarks.set_points(xy, codes, self.edges, self.selected)
        text = f"{self.camera} — {status_text}"
        if text != self.title.text():  # a label change re-lays out the widget: only when it changes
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

    def view_range(self) -> list[list[float]]:
        """Current zoom (x range, y range) in image pixels."""
        return [list(r) for r in self.box.viewRange()]

    def set_view_range(self, rng: list[list[float]]) -> None:
        """Restore a zoom."""
        self.box.setRange(xRange=rng[0], yRange=rng[1], padding=0)
