"""Project-out inverse compositional AAM fitting (Matthews & Baker 2004), coarse to fine.

Per iteration at a level: warp the canvas image onto the mean shape under the current shape (one remap),
subtract the mean appearance, Δp = R e with R = H^-1 SD^T precomputed (SD: steepest-descent images with the
appearance subspace projected out), compose the current warp with the inverse of the incremental one on the
mesh vertices (each vertex mapped through the affine maps of its triangles, averaged), and project the
result back onto the shape basis. All buffers belong to the `Fitter`, so the loop allocates nothing.
The fit error is the RMS of the residual outside the appearance subspace relative to the warped image's
contrast (unit-free: a few hundredths on a clean fit of a face like the training set's, ~1 off the face).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tracking.aam.model import AAM, PreparedLevel, apply_affine, canvas, invert_affine


@dataclass
class FitResult:
    """Outcome of one fit: image landmarks (n, 2) px, fit error, iterations, convergence, shape params."""

    shape: np.ndarray
    error: float
    iterations: int
    converged: bool
    params: np.ndarray  # non-rigid shape parameters at level 0 (level-0 canvas px)
    mahalanobis: float  # sqrt(sum b^2 / var) of the non-rigid parameters


_ROW = 1024  # remap maps are laid out as rows of this many pixels (OpenCV limits map sides to < 32767)


class _LevelBuffers:
    """Preallocated working arrays for the iterations of one level."""

    def __init__(self, lv: PreparedLevel) -> None:
        n = len(lv.s0)
        P, C = lv.warp.n_pixels, lv.channels
        rows = -(-P // _ROW)
        self.maps = np.full((2, rows * _ROW), -10.0, np.float32)  # padding samples fall outside the image
        self.mapx, self.mapy = self.maps[0].reshape(rows, _ROW), self.maps[1].reshape(rows, _ROW)
        self.vt32 = np.zeros((2, n), np.float32)
        self.gathered = np.zeros((2, 3, P), np.float32)
        self.sample_full = np.zeros((rows, _ROW) if C == 1 else (rows, _ROW, C), np.float32)
        self.sample = self.sample_full.reshape(rows * _ROW, C)[:P, 0] if C == 1 else \
            self.sample_full.reshape(rows * _ROW, C)[:P]
        self.err = np.zeros(lv.warp.n_pixels * lv.channels, np.float32)
        self.dp = np.zeros(lv.n_params, np.float32)
        self.dp64 = np.zeros(lv.n_params)
        self.p = np.zeros(lv.n_params)
        self.shape = np.zeros((n, 2))
        self.delta = np.zeros(2 * n)
        self.shapeT = np.zeros((2, n))
        self.vlin = np.zeros((2, n, 2))
        self.prod = np.zeros((2, n, 2))
        self.moved = np.zeros((2, n))
        self.dpp = np.zeros(lv.n_params)
        self.flat = np.zeros(2 * n)
        self.s0flat = lv.s0.ravel().copy()
        self.centred = np.zeros((lv.warp.n_pixels, lv.channels), np.float32)
        self.resid = np.zeros(lv.warp.n_pixels * lv.channels, np.float32)
        self.coef = np.zeros(len(lv.U_err32), np.float32)
        self.proj = np.zeros_like(self.resid)
        self.mean = np.zeros(lv.channels, np.float32)


class Fitter:
    """Fits one AAM to images; reusable (buffers are kept between fits). Not thread-safe."""

    def __init__(self, model: AAM, max_iters: tuple[int, ...] | int = 20, tol_px: float = 0.05) -> None:
        self.model = model
        self.levels = model.prepared()
        self.bufs = [_LevelBuffers(lv) for lv in self.levels]
        n_lv = len(self.levels)
        self.max_iters = (max_iters,) * n_lv if isinstance(max_iters, int) else tuple(max_iters)
        self.tol_px = tol_px
        k = len(model.shape_var)
        self._inv_sd = 1.0 / np.sqrt(np.maximum(model.shape_var, 1e-12)) if k else np.zeros(0)

    def fit(self, image: np.ndarray, init_shape: np.ndarray, *, start_level: int | None = None,
            max_iters: tuple[int, ...] | None = None, tol_px: float | None = None,
            grey_levels: tuple[int, int] = (0, 255)) -> FitResult:
        """Fit from `init_shape` (n, 2) image px; start_level=None starts at the coarsest level.

        tol_px: convergence threshold (RMS mesh update, level-0 canvas px; the Fitter's own by default).
        grey_levels: the image's black and white levels (16, 235 for studio-range luma; see `canvas`).
        """
        model = self.model
        top = len(self.levels) - 1 if start_level is None else min(start_level, len(self.levels) - 1)
        feats, A = canvas(model, image, np.asarray(init_shape, float), n_levels=top + 1, grey_levels=grey_levels)
        iters = max_iters or self.max_iters
        s = apply_affine(A, np.asarray(init_shape, float)) / 2.0 ** top
        total = 0
        converged = False
        for lv in range(top, -1, -1):
            b = self.bufs[lv]
            b.shape[...] = s
            self._project(self.levels[lv], b)
            it, converged = self._iterate(self.levels[lv], b, feats[lv], iters[lv],
                                          self.tol_px if tol_px is None else tol_px)
            total += it
            s = b.shape * 2.0 if lv > 0 else b.shape
        lv0, b0 = self.levels[0], self.bufs[0]
        error = self._error(lv0, b0, feats[0], resample=not (converged and total))
        params = b0.p[4:].copy()
        maha = float(np.sqrt(np.sum((params * self._inv_sd) ** 2))) if len(params) else 0.0
        shape = apply_affine(invert_affine(A), b0.shape)
        return FitResult(shape, error, total, converged, params, maha)

    def _project(self, lv: PreparedLevel, b: _LevelBuffers) -> None:
        """Replace b.shape by its projection onto the model: p = Q^T (s - s0), s = s0 + Q p."""
        np.subtract(b.shape.reshape(-1), b.s0flat, out=b.flat)
        np.matmul(lv.Q.T, b.flat, out=b.p)
        np.matmul(lv.Q, b.p, out=b.flat)
        np.add(b.flat, b.s0flat, out=b.shape.reshape(-1))

    def _iterate(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray, n_iter: int,
                 tol_px: float) -> tuple[int, bool]:
        """Inverse compositional iterations at one level; returns (iterations, converged)."""
        tol2 = (tol_px / 2.0 ** lv.level) ** 2 * len(lv.s0)
        for it in range(1, n_iter + 1):
            self._sample(lv, b, img)
            np.subtract(b.sample.reshape(-1), lv.a0, out=b.err)
            np.matmul(lv.R, b.err, out=b.dp)
            b.dp64[...] = b.dp
            self._compose(lv, b)
            if float(np.dot(b.delta, b.delta)) < tol2:
                return it, True
        return n_iter, False

    def _compose(self, lv: PreparedLevel, b: _LevelBuffers) -> None:
        """W(x; p) <- W(x; p) o W(x; dp)^-1 on the vertices, projected onto the shape basis.

        W(.; dp)^-1 moves vertex i of s0 to s0_i - d_i (first order, d = Q dp); mapping that through the
        affine map of each triangle incident on i gives s_i - L_t d_i (the affine part maps s0_i to s_i
        exactly), so the composed vertex is s_i - M_i d_i with M_i the mean of the incident L_t.
        M is linear in s, so all M_i come from one product with a precomputed matrix.
        Since s = s0 + Q p, the new parameters are p - Q^T (M d).
        """
        np.matmul(lv.Q, b.dp64, out=b.delta)
        b.shapeT[...] = b.shape.T
        np.matmul(b.shapeT, lv.vertex_lin, out=b.vlin.reshape(2, -1))  # vlin[a, i, b] = M_i[a, b]
        np.multiply(b.vlin, b.delta.reshape(1, -1, 2), out=b.prod)
        np.add(b.prod[..., 0], b.prod[..., 1], out=b.moved)  # moved[a, i] = (M_i d_i)[a]
        np.matmul(lv.QT_xy, b.moved.reshape(-1), out=b.dpp)
        np.subtract(b.p, b.dpp, out=b.p)
        np.matmul(lv.Q, b.p, out=b.flat)
        np.add(b.flat, b.s0flat, out=b.shape.reshape(-1))

    def _sample(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray) -> None:
        """Bilinear samples of the canvas `img` at the mesh pixels under b.shape, into b.sample (no allocation).

        The same as the level's PiecewiseAffineWarp.sample, with the positions from the pixels' three
        vertices (a small working set: the dense pixel-by-vertex matrix would be read every iteration).
        """
        P = lv.warp.n_pixels
        b.vt32[...] = b.shape.T
        b.vt32.take(lv.pix_vertex, axis=1, out=b.gathered)
        np.multiply(b.gathered, lv.pix_bary, out=b.gathered)
        pos = b.maps[:, :P]
        np.add(b.gathered[:, 0], b.gathered[:, 1], out=pos)
        np.add(pos, b.gathered[:, 2], out=pos)
        src = img[..., 0] if img.ndim == 3 and img.shape[2] == 1 else img
        cv2.remap(src, b.mapx, b.mapy, cv2.INTER_LINEAR, dst=b.sample_full, borderMode=cv2.BORDER_CONSTANT,
                  borderValue=0.0)

    def _error(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray, resample: bool = True) -> float:
        """Residual of the contrast-normalised warped image outside the appearance modes, over the template spread.

        The warped image is brought to the template's mean and contrast first, so a gain change leaves the
        error unchanged while a flat patch (black frame, face out of the picture) scores about 1.
        resample=False measures the samples of the last iteration (a converged fit: the mesh has moved less
        than the tolerance since), saving a warp.
        """
        if resample:
            self._sample(lv, b, img)
        x, e = b.centred, b.resid
        np.add.reduce(b.sample.reshape(x.shape), axis=0, out=b.mean)
        b.mean *= 1.0 / len(x)
        np.subtract(b.sample.reshape(x.shape), b.mean, out=x)
        flat = x.reshape(-1)
        contrast = float(np.sqrt(np.dot(flat, flat) / len(flat)))
        np.multiply(flat, lv.a_scale / max(contrast, 1e-3 * lv.a_scale), out=e)
        np.subtract(e, lv.a0_centred32, out=e)
        np.matmul(lv.U_err32, e, out=b.coef)
        np.matmul(b.coef, lv.U_err32, out=b.proj)
        e -= b.proj
        return float(np.sqrt(np.dot(e, e) / len(e)) / lv.a_scale)


def perturb(shape: np.ndarray, sigma: float, rng: np.random.Generator, size: float | None = None) -> np.ndarray:
    """Shape (n, 2) moved by a random similarity: rotation, scale and translation of ~sigma of the face size."""
    c = shape.mean(0)
    size = size or float(np.sqrt(np.prod(np.ptp(shape, axis=0))))
    ang = rng.normal(0, sigma)
    sc = 1 + rng.normal(0, sigma)
    t = rng.normal(0, sigma * size, 2)
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    return (shape - c) @ R.T * sc + c + t
