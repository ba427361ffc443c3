"""Piecewise-affine warps (PAW) between a triangulated reference shape and any shape with the same mesh.

A `PiecewiseAffineWarp` is built once for a reference shape (n x 2 vertices, in the reference frame's pixel
coordinates) and a triangle list. For each reference pixel it precomputes the triangle it lies in and its
barycentric coordinates, folded into one dense matrix `B` (pixels x vertices, three non-zeros a row), so the
position in an image of every reference pixel under a target shape `s` is simply `B @ s`. Sampling uses
bilinear interpolation (OpenCV's remap) into caller-owned buffers, so repeated warps allocate nothing.

Pixels are (x, y) with the origin at the centre of the top-left pixel. Pixels outside the mesh can be
included (`pixels="all"`): they use the nearest triangle's affine map (extrapolation), which is what a
gradient computed by finite differences at the mesh border needs.
"""

from __future__ import annotations

import cv2
import numpy as np

_ROW = 1024  # remap maps are laid out as rows of this many pixels (OpenCV limits map sides to < 32767)


def delaunay(points: np.ndarray) -> np.ndarray:
    """Delaunay triangulation (T, 3) int of 2D points (n, 2), counter-clockwise in (x, y-down) order."""
    from scipy.spatial import Delaunay

    tri = Delaunay(np.asarray(points, float)).simplices.astype(np.int64)
    return orient(points, tri)


def orient(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Reorder triangle vertices so all have the same (positive) signed area."""
    p = np.asarray(points, float)[triangles]
    area = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1])
    tri = np.array(triangles, np.int64, copy=True)
    flip = area < 0
    tri[flip, 1], tri[flip, 2] = triangles[flip, 2], triangles[flip, 1]
    return tri


def barycentric(xy: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (P, T, 3) of points xy (P, 2) in each triangle (T, 3) of vertices (n, 2)."""
    v = np.asarray(vertices, float)[triangles]  # (T, 3, 2)
    a, b, c = v[:, 0], v[:, 1], v[:, 2]
    d = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])  # (T,)
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    px = xy[:, None, 0] - c[None, :, 0]
    py = xy[:, None, 1] - c[None, :, 1]
    l1 = ((b[:, 1] - c[:, 1])[None] * px + (c[:, 0] - b[:, 0])[None] * py) / d[None]
    l2 = ((c[:, 1] - a[:, 1])[None] * px + (a[:, 0] - c[:, 0])[None] * py) / d[None]
    return np.stack([l1, l2, 1.0 - l1 - l2], axis=-1)


class PiecewiseAffineWarp:
    """Precomputed PAW from a reference mesh: `coords(shape)` and `sample(image, shape)` for any target."""

    def __init__(self, ref_points: np.ndarray, triangles: np.ndarray, size_hw: tuple[int, int],
                 pixels: str | np.ndarray = "inside") -> None:
        self.ref_points = np.asarray(ref_points, float)
        self.triangles = orient(self.ref_points, np.asarray(triangles, np.int64))
        self.size_hw = (int(size_hw[0]), int(size_hw[1]))
        h, w = self.size_hw
        ys, xs = np.mgrid[0:h, 0:w]
        grid = np.stack([xs.ravel(), ys.ravel()], -1).astype(float)
        bc_all = barycentric(grid, self.ref_points, self.triangles)  # (h*w, T, 3)
        score = bc_all.min(-1)
        best = score.argmax(-1)
        inside = score[np.arange(len(grid)), best] >= -1e-9
        self.mask = inside.reshape(h, w)
        if isinstance(pixels, str):
            sel = inside if pixels == "inside" else np.ones(len(grid), bool)
        else:
            sel = np.asarray(pixels, bool).ravel()
        self.selected = sel.reshape(h, w)
        self.pixels = grid[sel]  # (P, 2) reference-frame (x, y)
        self.tri_index = best[sel]
        self.bary = bc_all[np.flatnonzero(sel), self.tri_index]  # (P, 3)
        n, P = len(self.ref_points), len(self.pixels)
        B = np.zeros((P, n))
        rows = np.repeat(np.arange(P), 3)
        np.add.at(B, (rows, self.triangles[self.tri_index].ravel()), self.bary.ravel())
        self.B = B
        self.BT32 = np.ascontiguousarray(B.T.astype(np.float32))  # (n, P): maps = shape^T @ BT
        self.n_pixels = P
        self._rows = -(-P // _ROW)
        self._map = np.full((2, self._rows * _ROW), -10.0, np.float32)  # padding samples outside the image
        self._mapx = self._map[0].reshape(self._rows, _ROW)
        self._mapy = self._map[1].reshape(self._rows, _ROW)
        self._shapeT32 = np.zeros((2, n), np.float32)
        # triangle affine solve: A_t = V_t^T M_t^-1 with M_t = [[x], [y], [1]] of the reference vertices
        M = np.ones((len(self.triangles), 3, 3))
        M[:, :2, :] = np.transpose(self.ref_points[self.triangles], (0, 2, 1))
        self.Minv = np.linalg.inv(M)  # (T, 3, 3)
        self.Minv_lin = np.ascontiguousarray(self.Minv[:, :, :2])  # (T, 3, 2): linear parts only

    # -- positions ---------------------------------------------------------------------------------
    def coords(self, shape: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Image positions (P, 2) of the reference pixels under target vertices `shape` (n, 2)."""
        if out is None:
            return self.B @ np.asarray(shape, float)
        return np.matmul(self.B, shape, out=out)

    def _fill_map(self, shape: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Write the remap coordinates of `shape` into the internal (padded, planar) float32 maps."""
        self._shapeT32[...] = shape.T
        np.matmul(self._shapeT32, self.BT32, out=self._map[:, : self.n_pixels])
        return self._mapx, self._mapy

    def new_buffer(self, channels: int = 1) -> np.ndarray:
        """A float32 output buffer for `sample` ((P,) or (P, C)), padded internally to whole map rows."""
        full = np.zeros((self._rows * _ROW, channels), np.float32)
        return full[: self.n_pixels, 0] if channels == 1 else full[: self.n_pixels]

    def sample(self, image: np.ndarray, shape: np.ndarray, out: np.ndarray | None = None,
               border_value: float = 0.0) -> np.ndarray:
        """Bilinear samples of image (H, W[, C]) float32 at the reference pixels under `shape` -> (P[, C])."""
        img = image if image.dtype == np.float32 else image.astype(np.float32)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[..., 0]
        channels = 1 if img.ndim == 2 else img.shape[2]
        if out is None:
            out = self.new_buffer(channels)
        base = out.base if out.base is not None else out
        mx, my = self._fill_map(shape)
        dst_shape = (self._rows, _ROW) if channels == 1 else (self._rows, _ROW, channels)
        if base.size == self._rows * _ROW * channels and base.flags.c_contiguous:
            dst = base.reshape(dst_shape)
            cv2.remap(img, mx, my, cv2.INTER_LINEAR, dst=dst, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=border_value)
            return out
        res = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)
        out[...] = res.reshape(-1, channels)[: self.n_pixels].reshape(out.shape)
        return out

    def sample_batch(self, images: list[np.ndarray], shapes: np.ndarray) -> np.ndarray:
        """Samples of each image at its shape -> (N, P[, C]) float32 (for model building)."""
        return np.stack([self.sample(img, s).copy() for img, s in zip(images, shapes, strict=True)])

    def to_image(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Scatter per-pixel values (P[, C]) back into a reference-frame image (h, w[, C])."""
        h, w = self.size_hw
        extra = values.shape[1:]
        img = np.full((h * w, *extra), fill, values.dtype)
        img[self.selected.ravel()] = values
        return img.reshape(h, w, *extra)

    # -- per-triangle affine maps (warp composition) ------------------------------------------------
    def triangle_affines(self, shape: np.ndarray, out: np.ndarray | None = None,
                         work: np.ndarray | None = None) -> np.ndarray:
        """Affine maps (T, 2, 3) taking each reference triangle onto the same triangle of `shape`."""
        T = len(self.triangles)
        if work is None:
            work = np.empty((T, 3, 2))
        np.take(shape, self.triangles, axis=0, out=work)
        if out is None:
            out = np.empty((T, 2, 3))
        return np.matmul(work.transpose(0, 2, 1), self.Minv, out=out)

    def triangle_linear(self, shape: np.ndarray, out: np.ndarray, work: np.ndarray) -> np.ndarray:
        """Linear parts (T, 2, 2) of the per-triangle affine maps onto `shape` (into caller buffers)."""
        np.take(shape, self.triangles, axis=0, out=work)
        return np.matmul(work.transpose(0, 2, 1), self.Minv_lin, out=out)
