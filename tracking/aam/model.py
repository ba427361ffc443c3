"""The AAM itself: mean shape, shape basis (similarity folded in), per-level appearance, and precomputations.

Coordinates: every fit happens in a *canvas*, an image region resampled by a similarity transform so that
the initial shape lies roughly on the mean shape `s0` (level 0: the mean about `ref_width_px` wide). Level l
is level 0 reduced l times by cv2.pyrDown, so its coordinates are level-0 coordinates / 2**l.

Shape: s = s0 + Q p with Q (2n x (4 + k)) orthonormal; its first 4 columns span the 2D similarities of s0
(Matthews & Baker's global transform folded into the basis), the rest the non-rigid PCA modes with
variances `shape_var` (level-0 px^2). Points are interleaved (x0, y0, x1, y1, ...).

Appearance per level: mean `a0` over the mesh pixels and orthonormal modes; fitting projects the error out of
span(modes, a0, 1) so gain and bias changes of the lighting are absorbed too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from geometry.warp import PiecewiseAffineWarp
from tracking.aam.features import feature_fn, to_grey
from tracking.markup import Markup


@dataclass
class LevelAppearance:
    """Appearance model of one pyramid level: mean image over the canvas and PCA modes over the mesh."""

    mean_image: np.ndarray  # (h, w, C) float32, canvas-sized, extrapolated outside the mesh
    modes: np.ndarray  # (m, P*C) float32 orthonormal rows
    variances: np.ndarray  # (m,)


@dataclass
class CascadeStage:
    """One learnt fitting step at a level: dp = R e + bias from the project-out residual e (see fit)."""

    level: int
    R: np.ndarray  # (n_params, P*C) float32
    bias: np.ndarray  # (n_params,) float32


@dataclass
class StartCorrection:
    """A generic landmarker's systematic offset from the training labels (see tracking.aam.start_correction)."""

    canvas_px: np.ndarray  # (n, 2) per-point offset, level-0 canvas px (the start's own frame: scales with it)
    faces: int = 0  # training faces it was learnt from
    source: str = ""  # which start it corrects (app.jobs.aam.LANDMARKS_START)


@dataclass
class AAM:
    """An active appearance model (see module doc for the conventions)."""

    markup: Markup
    triangles: np.ndarray  # (T, 3)
    mean_shape: np.ndarray  # (n, 2) level-0 canvas px
    shape_modes: np.ndarray  # (k, n, 2) orthonormal, orthogonal to the similarity subspace
    shape_var: np.ndarray  # (k,) level-0 px^2
    canvas_hw: tuple[int, int]  # level-0 canvas size
    levels: list[LevelAppearance]
    features: str = "grey"
    ref_width_px: float = 70.0
    box_to_shape: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # dx, dy, scale
    error_stats: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    cascade: list[CascadeStage] = field(default_factory=list)  # learnt steps, coarse level first
    start_correction: StartCorrection | None = None  # the generic landmarks' learnt offset, if any
    _prepared: list | None = field(default=None, repr=False)

    @property
    def n_points(self) -> int:
        """Landmark count."""
        return len(self.mean_shape)

    @property
    def n_levels(self) -> int:
        """Pyramid levels."""
        return len(self.levels)

    def basis(self) -> np.ndarray:
        """Q (2n, 4 + k): orthonormal similarity + non-rigid shape basis."""
        return shape_basis(self.mean_shape, self.shape_modes)

    def level_shape(self, level: int) -> np.ndarray:
        """Mean shape in level `level` canvas coordinates."""
        return self.mean_shape / 2.0 ** level

    def level_hw(self, level: int) -> tuple[int, int]:
        """Canvas size of a level."""
        h, w = self.canvas_hw
        for _ in range(level):
            h, w = (h + 1) // 2, (w + 1) // 2
        return h, w

    def prepared(self) -> list[PreparedLevel]:
        """Per-level fitting precomputations (built once, cached)."""
        if self._prepared is None:
            Q = self.basis()
            self._prepared = [PreparedLevel(self, lv, Q) for lv in range(self.n_levels)]
        return self._prepared

    def invalidate(self) -> None:
        """Drop cached precomputations after the model changed."""
        self._prepared = None


def shape_basis(mean: np.ndarray, modes: np.ndarray) -> np.ndarray:
    """Orthonormal Q = [similarities of the mean | non-rigid modes] with interleaved (x, y) rows."""
    c = mean - mean.mean(0)
    n = len(mean)
    sim = np.stack([c.ravel(), np.stack([-c[:, 1], c[:, 0]], -1).ravel(),
                    np.tile([1.0, 0.0], n), np.tile([0.0, 1.0], n)], axis=1)
    cols = np.concatenate([sim, modes.reshape(len(modes), -1).T], axis=1) if len(modes) else sim
    q, r = np.linalg.qr(cols)
    return q * np.sign(np.diag(r))[None, :]


class PreparedLevel:
    """Everything the project-out inverse compositional fit needs at one level, precomputed."""

    def __init__(self, model: AAM, level: int, Q: np.ndarray) -> None:
        app = model.levels[level]
        self.level = level
        self.s0 = model.level_shape(level)
        self.hw = model.level_hw(level)
        self.warp = PiecewiseAffineWarp(self.s0, model.triangles, self.hw)
        self.channels = app.mean_image.shape[2]
        mask = self.warp.selected
        a0 = app.mean_image[mask].astype(np.float64)  # (P, C)
        self.a0 = a0.ravel().astype(np.float32)
        self.a_scale = float(np.std(a0)) + 1e-6
        # projected-out subspace: appearance modes, the mean and a constant per channel (gain and bias)
        P, C = a0.shape
        extra = [a0.ravel()]
        for ch in range(C):
            one = np.zeros((P, C))
            one[:, ch] = 1.0
            extra.append(one.ravel())
        span = np.concatenate([app.modes.astype(np.float64), np.stack(extra)], axis=0)
        u, s, _ = np.linalg.svd(span.T, full_matrices=False)
        self.U = u[:, s > 1e-8 * s[0]].T.copy()  # (m', P*C) orthonormal rows
        # for the fit error: modes and constants only (the image is contrast-normalised instead)
        span_e = np.concatenate([app.modes.astype(np.float64), np.stack(extra[1:])], axis=0)
        u, s, _ = np.linalg.svd(span_e.T, full_matrices=False)
        self.U_err = u[:, s > 1e-8 * s[0]].T.copy()
        self.a0_centred = (a0 - a0.mean(0)).ravel()
        self.a0_centred32 = self.a0_centred.astype(np.float32)
        self.U_err32 = self.U_err.astype(np.float32)
        # template gradient (finite differences over the canvas-sized mean image)
        gy, gx = np.gradient(app.mean_image.astype(np.float64), axis=(0, 1))  # (h, w, C)
        gxm, gym = gx[mask], gy[mask]  # (P, C)
        self.Q = Q
        n = model.n_points
        Qx, Qy = Q[0::2], Q[1::2]  # (n, np)
        Jx = self.warp.B @ Qx  # (P, np): d x / d p of each pixel
        Jy = self.warp.B @ Qy
        sd = gxm[:, :, None] * Jx[:, None, :] + gym[:, :, None] * Jy[:, None, :]  # (P, C, np)
        sd = sd.reshape(P * C, -1)
        sd -= self.U.T @ (self.U @ sd)
        H = sd.T @ sd
        self.R = np.linalg.solve(H + 1e-9 * np.trace(H) * np.eye(len(H)), sd.T).astype(np.float32)
        self.n_params = Q.shape[1]
        # one product gives a project-out step and the fit error together (see Fitter._fused): the rows are
        # R, the error subspace U_err, the centred mean appearance, its part outside U_err, one row per channel
        w = self.a0_centred - self.U_err.T @ (self.U_err @ self.a0_centred)
        ones = np.zeros((C, P * C))
        for ch in range(C):
            ones[ch, ch::C] = 1.0
        self.G = np.concatenate([self.R, self.U_err32, self.a0_centred32[None], w[None].astype(np.float32),
                                 ones.astype(np.float32)], axis=0)
        self.g_u = slice(self.n_params, self.n_params + len(self.U_err))  # where each part's product lands
        self.g_a0 = self.n_params + len(self.U_err)
        self.g_sums = slice(self.g_a0 + 2, self.g_a0 + 2 + C)
        self.ww = float(w @ w)
        self.a0c2 = float(self.a0_centred @ self.a0_centred)
        # vertex averaging over incident triangles (warp composition)
        tri = self.warp.triangles
        T = len(tri)
        inc = np.zeros((n, T))
        inc[tri.ravel(), np.repeat(np.arange(T), 3)] = 1.0
        self.avg = inc / inc.sum(1, keepdims=True).clip(min=1)  # (n, T): mean over incident triangles
        self.tri = tri
        # the vertex-averaged linear parts are linear in the shape: M[a, i, b] = sum_v shape[v, a] C[v, i, b]
        C = np.zeros((n, n, 2))
        minv = self.warp.Minv_lin  # (T, 3, 2)
        for j in range(3):
            np.add.at(C, tri[:, j], self.avg.T[:, :, None] * minv[:, j, None, :])
        self.vertex_lin = C.reshape(n, 2 * n)  # (n, 2n): shape^T (2, n) @ this -> M as (2, n, 2)
        self.QT_xy = np.ascontiguousarray(np.concatenate([Q[0::2].T, Q[1::2].T], axis=1))  # (np, 2n): x then y
        # the whole composition in parameters: Fitter._compose takes p to p - J(p) dp with J linear in the
        # shape, so in p: J(p) = J0 + sum_k p_k J_k (the tracker's plain steps use these two products)
        Qr = Q.reshape(n, 2, -1)
        VL = C  # (n, n, 2): vertex_lin as [v, i, b]
        A = np.stack([np.einsum("mi,jib,ibl->jml", self.QT_xy[:, a * n:(a + 1) * n], VL, Qr) for a in range(2)])
        self.compose_J0 = np.einsum("ja,ajml->ml", self.s0, A)
        n_p = Q.shape[1]
        self.compose_Jp = np.ascontiguousarray(np.einsum("jak,ajml->kml", Qr, A).reshape(n_p, n_p * n_p))
        # the warp's pixels as barycentric combinations of their triangle's 3 vertices, (3, P) each: the
        # positions under a shape are 3 gathers instead of a product with the dense (P, n) matrix (~1 MB)
        self.pix_vertex = np.ascontiguousarray(self.warp.triangles[self.warp.tri_index].T).astype(np.intp)
        self.pix_bary = np.ascontiguousarray(self.warp.bary.T).astype(np.float32)
        # ... and, as positions are linear in the shape parameters (s = s0 + Q p), the pixels' (x, y) pairs,
        # interleaved, are pix_s0 + p pix_QT: one (n_params, 2P) product for the tracker's plain steps (a row
        # vector times a wide matrix: OpenBLAS runs it on one thread, unlike a tall one or a complex one)
        bary = self.warp.bary.T
        pq = sum(bary[k][:, None, None] * Q.reshape(n, 2, -1)[self.pix_vertex[k]] for k in range(3))  # (P, 2, np)
        self.pix_QT = np.ascontiguousarray(pq.reshape(2 * len(pq), -1).T, np.float32)
        self.pix_s0 = np.ascontiguousarray(sum(bary[k][:, None] * self.s0[self.pix_vertex[k]] for k in range(3))
                                           .reshape(-1), np.float32)


def normalising_similarity(shape: np.ndarray, target: np.ndarray) -> np.ndarray:
    """2x3 similarity A minimising |A [shape; 1] - target|^2 (2D, closed form, no reflection).

    With u, v the centred points as complex numbers, the rotation-scale is a = sum(conj(u) v) / sum(|u|^2);
    its real and imaginary parts come from the 2x2 cross-moment matrix of the centred points.
    """
    s = np.asarray(shape, float)
    t = np.asarray(target, float)
    ms, mt = np.add.reduce(s, 0) / len(s), np.add.reduce(t, 0) / len(t)  # means (np.mean's overhead x 4)
    cs = s - ms
    m = cs.T @ (t - mt)
    den = max(float(np.vdot(cs, cs)), 1e-12)
    a_re, a_im = (m[0, 0] + m[1, 1]) / den, (m[0, 1] - m[1, 0]) / den
    b_re = mt[0] - (a_re * ms[0] - a_im * ms[1])
    b_im = mt[1] - (a_im * ms[0] + a_re * ms[1])
    return np.array([[a_re, -a_im, b_re], [a_im, a_re, b_im]])


def apply_affine(A: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 2x3 affine map to points (n, 2)."""
    return pts @ A[:, :2].T + A[:, 2]


def invert_affine(A: np.ndarray) -> np.ndarray:
    """Inverse of a 2x3 affine map."""
    return cv2.invertAffineTransform(A)


def canvas(model: AAM, image: np.ndarray, shape: np.ndarray, n_levels: int | None = None,
           grey_levels: tuple[int, int] = (0, 255)) -> tuple[list[np.ndarray], np.ndarray]:
    """Resample the region of `image` around `shape` into level canvases of features -> (levels, A img->canvas).

    n_levels: how many levels to make, finest first (all by default; a fit that starts at level 0 needs one).
    grey_levels: the image's black and white levels (studio-range luma: 16, 235); the crop is mapped to
    0-255 grey, as models are built from, so only the pixels the fit looks at are converted.

    Only a crop around the shape is touched: it is converted to grey, halved with pyrDown while the face is
    more than ~1.4x the reference size (anti-aliasing), then warped by the similarity taking `shape` onto
    the mean shape. Returns feature images per level (finest first) and the 2x3 image->canvas map.
    """
    A = normalising_similarity(shape, model.mean_shape)
    (a, b, tx), (c, d, ty) = A.tolist()
    scale = float(np.hypot(a, c))
    h, w = model.canvas_hw
    # the canvas corners in the image (inverse map, in plain floats: this runs once per fit)
    det = a * d - b * c
    ia, ib, ic, id_ = d / det, -b / det, -c / det, a / det
    itx, ity = -(ia * tx + ib * ty), -(ic * tx + id_ * ty)
    ax, bx, ay, by = ia * w, ib * h, ic * w, id_ * h  # corner offsets from the canvas origin's image point
    x0 = math.floor(itx + min(ax, 0.0) + min(bx, 0.0)) - 2
    y0 = math.floor(ity + min(ay, 0.0) + min(by, 0.0)) - 2
    x1 = math.ceil(itx + max(ax, 0.0) + max(bx, 0.0)) + 3
    y1 = math.ceil(ity + max(ay, 0.0) + max(by, 0.0)) + 3
    H, W = image.shape[:2]
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    fn, _ = feature_fn(model.features)
    if cx1 - cx0 < 2 or cy1 - cy0 < 2:
        crop = np.zeros((2, 2), np.uint8)
        cx0 = cy0 = 0
    else:
        crop = to_grey(image[cy0:cy1, cx0:cx1])
    k = 0
    while scale * 2 ** k < 0.7 and min(crop.shape[:2]) >= 8:
        crop = cv2.pyrDown(crop)
        k += 1
    # canvas = A (image), image = 2^k * small + crop offset  (pyrDown: small i <-> full 2i)
    f = 2.0 ** k
    M = np.array([[a * f, b * f, a * cx0 + b * cy0 + tx], [c * f, d * f, c * cx0 + d * cy0 + ty]])
    crop = crop.astype(np.float32)
    if tuple(grey_levels) != (0, 255):
        black, white = grey_levels
        crop = (crop - black) * (255.0 / (white - black))
    grey = cv2.warpAffine(crop, M, (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out = [fn(grey)]
    for _ in range(1, model.n_levels if n_levels is None else n_levels):
        grey = cv2.pyrDown(grey)
        out.append(fn(grey))
    return out, A
