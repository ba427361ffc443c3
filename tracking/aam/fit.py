"""AAM fitting, coarse to fine: a learnt project-out cascade, then guarded project-out inverse compositional steps.

Per level, the shape starts at that level's scale (the finer level's shape halved, or the start shape
mapped into the canvas). Two kinds of steps share one residual, the contrast-normalised warped image minus
the mean appearance with the appearance modes and per-channel constants projected out (the fit error is its
RMS over the template spread: a few hundredths on a clean fit, ~1 off the face):
  * cascade stages learnt at build time (`tracking.aam.cascade`, project-out cascaded regression): the
    parameter update is a learnt linear map of the residual, dp = R e + c (additive, level canvas px);
  * project-out inverse compositional iterations (Matthews & Baker 2004): dp = R e with R = H^-1 SD^T
    precomputed, the warp composed with the inverse of the incremental one on the mesh vertices.
Every candidate is scored by the fit error; a step that raises it is halved (up to `halvings` times) and then
abandoned, so each level keeps its best iterate, and a fit whose final error is not below the error of the
shape it was given returns that shape unchanged: no fit ends worse than its start by its own measure.
A level converges when the error changes by less than `rel_tol` (relative) or the mesh moves less than
`tol_px`; the result says whether the iteration cap was hit. All buffers belong to the `Fitter`, so the loop
allocates nothing.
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
    start_error: float = float("nan")  # the fit error of the shape it was given
    max_iterations: int = 0  # the iteration cap (cascade stages + iterations over the levels fitted)
    hit_cap: bool = False  # the finest level used all its iterations without converging
    kept_start: bool = False  # no step lowered the error: the shape given is returned unchanged


STAGE_REFINE_MIN = 50  # training images from which "auto" refines with the learnt stage
_ROW = 1024  # remap maps are laid out as rows of this many pixels (OpenCV limits map sides to < 32767)


class _LevelBuffers:
    """Preallocated working arrays for the iterations of one level."""

    def __init__(self, lv: PreparedLevel) -> None:
        n = len(lv.s0)
        P, C = lv.warp.n_pixels, lv.channels
        rows = -(-P // _ROW)
        # positions as complex x + iy: one 8-byte gather per vertex, and the buffer is OpenCV's 2-channel map
        self.pos = np.full(rows * _ROW, -10.0 - 10.0j, np.complex64)  # padding samples fall outside the image
        self.map2 = self.pos.view(np.float32).reshape(rows, _ROW, 2)
        self.vc = np.zeros(n, np.complex64)
        self.gathered = np.zeros((3, P), np.complex64)
        self.sample_full = np.zeros((rows, _ROW) if C == 1 else (rows, _ROW, C), np.float32)
        self.sample = self.sample_full.reshape(rows * _ROW, C)[:P, 0] if C == 1 else \
            self.sample_full.reshape(rows * _ROW, C)[:P]
        self.dp = np.zeros(lv.n_params, np.float32)
        self.dp64 = np.zeros(lv.n_params)
        self.dp_best = np.zeros(lv.n_params)
        self.p = np.zeros(lv.n_params)
        self.p_best = np.zeros(lv.n_params)
        self.shape = np.zeros((n, 2))
        self.shape_best = np.zeros((n, 2))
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
        self.y = np.zeros(P * C, np.float32)
        self.g = np.zeros(len(lv.G), np.float32)
        self.g_fresh = False  # b.g belongs to b.sample (set by _measure)
        self.gain = 1.0  # the contrast gain c of the last _fused
        self.exact = False  # the last _fused fell back to the residual vector (b.resid is valid)
        self.k_tmp = np.zeros(lv.n_params, np.float32)
        self.p32 = np.zeros(lv.n_params, np.float32)  # b.p as float32, for PreparedLevel.pix_QT
        self.pos_xy = self.pos.view(np.float32)  # the positions as interleaved x, y
        self.J = np.zeros((lv.n_params, lv.n_params))  # the composition's J(p) (PreparedLevel.compose_J0)


class Fitter:
    """Fits one AAM to images; reusable (buffers are kept between fits). Not thread-safe: one per worker."""

    def __init__(self, model: AAM, max_iters: tuple[int, ...] | int | None = None, tol_px: float = 0.05,
                 rel_tol: float = 1e-3, halvings: int = 2, cascade: bool = True, refine: str = "auto") -> None:
        """max_iters: refining iterations per level (finest first), 20 by default (10 after a cascade).

        refine: what the iterations are: "project-out" inverse compositional steps, or "stage", repeats of the
        level's last learnt stage (a learnt fixed point); "auto" is "stage" for a cascade learnt from
        STAGE_REFINE_MIN images or more, as project-out steps after it lower the fit error on real faces
        while moving the landmarks away (AFW, 87 faces: NME 0.057 -> 0.078); a handful of one person's
        frames teach a rougher fixed point than project-out reaches (the tiny demo's cross-view recovery).
        """
        self.model = model
        self.levels = model.prepared()
        self.bufs = [_LevelBuffers(lv) for lv in self.levels]
        n_lv = len(self.levels)
        learnt = bool(model.cascade) and cascade and model.parameters.get("cascade_images", 0) >= STAGE_REFINE_MIN
        self.refine = ("stage" if learnt else "project-out") if refine == "auto" else refine
        if max_iters is None:
            max_iters = 10 if self.refine == "stage" else 20
        self.max_iters = (max_iters,) * n_lv if isinstance(max_iters, int) else tuple(max_iters)
        self.tol_px = tol_px
        self.rel_tol = rel_tol
        self.halvings = halvings
        self.stages = [[st for st in model.cascade if st.level == lv] for lv in range(n_lv)] if cascade \
            else [[] for _ in range(n_lv)]
        # the repeated last stage of each level scores and steps from one product too (see _stage_fused)
        self._repeat_G = [self._stage_product(lv, st[-1]) if st and self.refine == "stage" else None
                          for lv, st in zip(self.levels, self.stages)]
        k = len(model.shape_var)
        self._inv_sd = 1.0 / np.sqrt(np.maximum(model.shape_var, 1e-12)) if k else np.zeros(0)

    def track(self, image: np.ndarray, init_shape: np.ndarray, max_iters: int, tol_px: float,
              grey_levels: tuple[int, int] = (0, 255)) -> FitResult:
        """A frame-to-frame tracking fit from the previous frame's shape: the finest level's guarded
        project-out steps (`_iterate`) and nothing else, i.e. `fit(start_level=0, cascade=False)` without
        its per-fit extras (the start is a model shape already; positions and compositions in parameters)."""
        init = np.asarray(init_shape, float)
        feats, A = canvas(self.model, image, init, n_levels=1, grey_levels=grey_levels)
        lv, b = self.levels[0], self.bufs[0]
        start_c = apply_affine(A, init)
        b.shape[...] = start_c
        self._project(lv, b)
        start_error = None
        if float(np.abs(b.shape - start_c).max()) >= 1e-4:  # not a model shape (an edit): its own error counts
            b.shape[...] = start_c
            start_error = self._measure(lv, b, feats[0])
            self._project(lv, b)
        self._sample_p(lv, b, feats[0])
        error = self._fused(lv, b)
        start_error = error if start_error is None else start_error
        it, converged, error = self._iterate(lv, b, feats[0], max_iters, tol_px, error)
        params = b.p[4:].copy()
        maha = float(np.sqrt(np.sum((params * self._inv_sd) ** 2))) if len(params) else 0.0
        if not error < start_error:  # nothing lowered the error: hand back the shape given
            return FitResult(init.copy(), start_error, it, converged, *self._params(start_c), start_error,
                             max_iters, not converged, True)
        shape = apply_affine(invert_affine(A), b.shape)
        return FitResult(shape, error, it, converged, params, maha, start_error, max_iters, not converged, False)

    def fit(self, image: np.ndarray, init_shape: np.ndarray, *, start_level: int | None = None,
            max_iters: tuple[int, ...] | None = None, tol_px: float | None = None,
            grey_levels: tuple[int, int] = (0, 255), cascade: bool = True) -> FitResult:
        """Fit from `init_shape` (n, 2) image px; start_level=None starts at the coarsest level.

        tol_px: convergence threshold (RMS mesh update, level-0 canvas px; the Fitter's own by default).
        grey_levels: the image's black and white levels (16, 235 for studio-range luma; see `canvas`).
        cascade=False skips the learnt stages (the tracker's frame-to-frame fits need only a few steps).
        """
        init = np.asarray(init_shape, float)
        top = len(self.levels) - 1 if start_level is None else min(start_level, len(self.levels) - 1)
        feats, A = canvas(self.model, image, init, n_levels=top + 1, grey_levels=grey_levels)
        iters = max_iters or self.max_iters
        tol = self.tol_px if tol_px is None else tol_px
        start_c = apply_affine(A, init)
        b0 = self.bufs[0]
        b0.shape[...] = start_c
        self._project(self.levels[0], b0)
        in_span = top == 0 and float(np.abs(b0.shape - start_c).max()) < 1e-4  # e.g. the previous frame's fit
        b0.shape[...] = start_c
        start_error = None if in_span else self._measure(self.levels[0], b0, feats[0])  # None: the level's first
        s = start_c / 2.0 ** top
        total = cap = 0
        converged = False
        error = np.inf
        for lv in range(top, -1, -1):
            b = self.bufs[lv]
            b.shape[...] = s
            self._project(self.levels[lv], b)
            stages = self.stages[lv] if cascade else []
            # the stages regress from the residual vector; project-out steps need only its norm
            error = (self._error if stages else self._measure)(self.levels[lv], b, feats[lv])
            start_error = error if start_error is None else start_error
            for st in stages:
                error = self._stage(self.levels[lv], b, feats[lv], st, error)
            if stages and self.refine == "stage":
                it, converged, error = self._repeat(self.levels[lv], b, feats[lv], stages[-1], iters[lv], tol, error)
            else:
                it, converged, error = self._iterate(self.levels[lv], b, feats[lv], iters[lv], tol, error)
            total += it + len(stages)
            cap += iters[lv] + len(stages)
            s = b.shape * 2.0 if lv > 0 else b.shape
        hit_cap = not converged and iters[0] > 0
        if not error < start_error:  # nothing lowered the error: hand back the shape given
            return FitResult(init.copy(), start_error, total, converged, *self._params(start_c),
                             start_error, cap, hit_cap, True)
        shape = apply_affine(invert_affine(A), b0.shape)
        params = b0.p[4:].copy()
        maha = float(np.sqrt(np.sum((params * self._inv_sd) ** 2))) if len(params) else 0.0
        return FitResult(shape, error, total, converged, params, maha, start_error, cap, hit_cap, False)

    def fit_best(self, image: np.ndarray, starts: np.ndarray, **kwargs) -> FitResult:
        """The lowest-error fit over several starts (k, n, 2) px, e.g. a detector box's start moved about."""
        best = None
        for start in starts:
            r = self.fit(image, start, **kwargs)
            best = r if best is None or r.error < best.error else best
        return best

    def _params(self, shape_c: np.ndarray) -> tuple[np.ndarray, float]:
        """Non-rigid parameters and their Mahalanobis distance for a level-0 canvas shape."""
        lv = self.levels[0]
        params = lv.Q.T[4:] @ (shape_c.ravel() - self.bufs[0].s0flat)
        return params, float(np.sqrt(np.sum((params * self._inv_sd) ** 2))) if len(params) else 0.0

    def _project(self, lv: PreparedLevel, b: _LevelBuffers) -> None:
        """Replace b.shape by its projection onto the model: p = Q^T (s - s0), s = s0 + Q p."""
        np.subtract(b.shape.reshape(-1), b.s0flat, out=b.flat)
        np.matmul(lv.Q.T, b.flat, out=b.p)
        self._shape_from_p(lv, b)

    @staticmethod
    def _shape_from_p(lv: PreparedLevel, b: _LevelBuffers) -> None:
        """b.shape = s0 + Q b.p."""
        np.matmul(lv.Q, b.p, out=b.flat)
        np.add(b.flat, b.s0flat, out=b.shape.reshape(-1))
        b.g_fresh = False

    @staticmethod
    def _keep(b: _LevelBuffers) -> None:
        """Remember the current iterate as the best one."""
        b.p_best[...] = b.p
        b.shape_best[...] = b.shape

    @staticmethod
    def _restore(b: _LevelBuffers) -> None:
        """Go back to the best iterate."""
        b.p[...] = b.p_best
        b.shape[...] = b.shape_best

    def _stage(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray, st, error: float) -> float:
        """One learnt cascade step from b.resid (the residual at b.shape); halved while it raises the error."""
        np.matmul(st.R, b.resid, out=b.dp)
        b.dp += st.bias
        return self._halving(lv, b, error, lambda: self._error(lv, b, img))

    def _halving(self, lv: PreparedLevel, b: _LevelBuffers, error: float, evaluate) -> float:
        """Take the step b.dp from the current iterate, halving it (up to self.halvings times) while
        `evaluate()` (the error at b.shape, leaving the residual or product there) does not fall below `error`;
        when no step helps, go back to the start and evaluate there again (for the next step)."""
        b.dp_best[...] = b.dp
        self._keep(b)
        step = 1.0
        for _ in range(self.halvings + 1):
            np.multiply(b.dp_best, step, out=b.dp64)
            np.add(b.p_best, b.dp64, out=b.p)
            self._shape_from_p(lv, b)
            e = evaluate()
            if e < error:
                return e
            step *= 0.5
        self._restore(b)
        evaluate()
        return error

    @staticmethod
    def _stage_product(lv: PreparedLevel, st) -> tuple[np.ndarray, np.ndarray]:
        """(G, R w) for a stage: the level's product rows with the stage's R in place of the project-out one."""
        G = np.concatenate([st.R, lv.G[lv.n_params:]], axis=0)
        return G, (st.R.astype(np.float64) @ lv.G[lv.g_a0 + 1].astype(np.float64)).astype(np.float32)

    def _stage_fused(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray, st, error: float,
                     G: np.ndarray, Rw: np.ndarray) -> float:
        """`_stage` from the product of the last `_fused` with G: the stage's R lies outside U_err (it is
        learnt from projected residuals), so R e = c R y + (c - 1) R w, and no residual vector is formed."""
        if b.exact:
            np.matmul(st.R, b.resid, out=b.dp)
        else:
            np.multiply(b.g[:lv.n_params], b.gain, out=b.dp)
            np.multiply(Rw, b.gain - 1.0, out=b.k_tmp)
            b.dp += b.k_tmp
        b.dp += st.bias
        return self._halving(lv, b, error, lambda: self._sampled_error(lv, b, img, G))

    def _sampled_error(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray, G: np.ndarray) -> float:
        """Sample the image at b.shape and take the fused product with G; returns the error there."""
        self._sample(lv, b, img)
        return self._fused(lv, b, G)

    def _repeat(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray, st, n_iter: int, tol_px: float,
                error: float) -> tuple[int, bool, float]:
        """Repeat a learnt stage until the error stops falling by rel_tol or the mesh moves less than tol_px."""
        tol2 = (tol_px / 2.0 ** lv.level) ** 2 * len(lv.s0)
        G, Rw = self._repeat_G[lv.level]
        self._fused(lv, b, G)  # b.sample is at b.shape: the last stage left it there
        for it in range(1, n_iter + 1):
            e = self._stage_fused(lv, b, img, st, error, G, Rw)
            np.subtract(b.shape.reshape(-1), b.shape_best.reshape(-1), out=b.delta)
            done = not e < error or error - e < self.rel_tol * error or float(np.dot(b.delta, b.delta)) < tol2
            error = e
            if done:
                return it, True, error
        return n_iter, False, error

    def _iterate(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray, n_iter: int, tol_px: float,
                 error: float) -> tuple[int, bool, float]:
        """Guarded inverse compositional iterations at one level from b.shape (sampled, with `error`).

        Returns (iterations, converged, error of the best iterate, which b.shape holds).
        A full step that moves the mesh less than tol_px has converged: it is taken without a warp to score
        it (error stays that of the last scored iterate, less than tol_px away), as Gauss-Newton steps that
        small are below the error's interpolation noise and would be halved for nothing.
        """
        tol2 = (tol_px / 2.0 ** lv.level) ** 2 * len(lv.s0)
        if not b.g_fresh:  # after cascade stages: the step from the samples the last stage left
            self._fused(lv, b)
        step, fresh = 1.0, True
        for it in range(1, n_iter + 1):
            if fresh:  # b.g belongs to the best iterate: a new descent direction
                b.dp_best[...] = b.g[:lv.n_params]
                b.p_best[...] = b.p
            np.multiply(b.dp_best, step, out=b.dp64)
            moved2 = self._compose_p(lv, b)  # in parameters; b.shape follows when the level ends
            if fresh and moved2 < tol2:
                self._shape_from_p(lv, b)
                return it, True, error
            self._sample_p(lv, b, img)
            e = self._fused(lv, b)
            if e < error:
                done = moved2 < tol2 or error - e < self.rel_tol * error
                error, step, fresh = e, 1.0, True
                if done:
                    self._shape_from_p(lv, b)
                    return it, True, error
                continue
            b.p[...] = b.p_best
            fresh = False
            step *= 0.5
            if step < 0.5 ** self.halvings or moved2 < tol2:  # no smaller step is worth trying: a minimum
                self._shape_from_p(lv, b)
                return it, True, error
        self._shape_from_p(lv, b)
        return n_iter, False, error

    @staticmethod
    def _sample_p(lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray) -> None:
        """`_sample` from the parameters (b.shape = s0 + Q b.p): positions as p pix_QT + pix_s0."""
        b.p32[...] = b.p
        pos = b.pos_xy[:2 * lv.warp.n_pixels]
        np.matmul(b.p32, lv.pix_QT, out=pos)
        pos += lv.pix_s0
        src = img[..., 0] if img.ndim == 3 and img.shape[2] == 1 else img
        cv2.remap(src, b.map2, None, cv2.INTER_LINEAR, dst=b.sample_full, borderMode=cv2.BORDER_CONSTANT,
                  borderValue=0.0)
        b.g_fresh = False

    @staticmethod
    def _compose_p(lv: PreparedLevel, b: _LevelBuffers) -> float:
        """`_compose` in parameters (p <- p - J(p) dp, see PreparedLevel.compose_J0); returns |Q dp|^2 = |dp|^2.
        b.shape is not updated (the caller's _keep / _restore / final _shape_from_p see to it)."""
        np.matmul(b.p, lv.compose_Jp, out=b.J.reshape(-1))
        b.J += lv.compose_J0
        np.matmul(b.J, b.dp64, out=b.dpp)
        b.p -= b.dpp
        return float(np.dot(b.dp64, b.dp64))

    def _compose(self, lv: PreparedLevel, b: _LevelBuffers) -> None:
        """W(x; p) <- W(x; p) o W(x; dp)^-1 on the vertices (dp in b.dp64), projected onto the shape basis.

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
        self._shape_from_p(lv, b)

    def _sample(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray) -> None:
        """Bilinear samples of the canvas `img` at the mesh pixels under b.shape, into b.sample (no allocation).

        The same as the level's PiecewiseAffineWarp.sample, with the positions from the pixels' three
        vertices (a small working set: the dense pixel-by-vertex matrix would be read every iteration).
        """
        P = lv.warp.n_pixels
        b.vc.real, b.vc.imag = b.shape[:, 0], b.shape[:, 1]
        b.vc.take(lv.pix_vertex, out=b.gathered)
        np.multiply(b.gathered, lv.pix_bary, out=b.gathered)
        pos = b.pos[:P]
        np.add(b.gathered[0], b.gathered[1], out=pos)
        np.add(pos, b.gathered[2], out=pos)
        src = img[..., 0] if img.ndim == 3 and img.shape[2] == 1 else img
        cv2.remap(src, b.map2, None, cv2.INTER_LINEAR, dst=b.sample_full, borderMode=cv2.BORDER_CONSTANT,
                  borderValue=0.0)
        b.g_fresh = False

    def _error(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray) -> float:
        """Sample at b.shape; residual of the contrast-normalised warp outside the appearance modes (b.resid).

        The warped image is brought to the template's mean and contrast first, so a gain change leaves the
        error unchanged while a flat patch (black frame, face out of the picture) scores about 1. Returns
        the residual's RMS over the template spread; b.resid is what the cascade stages regress from.
        """
        self._sample(lv, b, img)
        return self._residual(lv, b)

    @staticmethod
    def _residual(lv: PreparedLevel, b: _LevelBuffers) -> float:
        """The fit error and residual vector (b.resid) of the samples in b.sample (see `_error`)."""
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

    def _measure(self, lv: PreparedLevel, b: _LevelBuffers, img: np.ndarray) -> float:
        """Sample at b.shape and return the fit error of `_error` (no residual vector), leaving the step in b.g."""
        self._sample(lv, b, img)
        return self._fused(lv, b)

    @staticmethod
    def _fused(lv: PreparedLevel, b: _LevelBuffers, G: np.ndarray | None = None) -> float:
        """The fit error of b.sample from one product g = G y (y = samples - a0), which also holds R y.

        With x the samples, y = x - a0 and c the contrast gain of `_error`, its residual is
        P(c x - c mean - a0c) = c P y + (c - 1) w (P projects out U_err, which holds the constants;
        w = P a0c), so |residual|^2 = c^2 (|y|^2 - |U_err y|^2) + 2 c (c - 1) y.w + (c - 1)^2 |w|^2; the
        contrast comes from |y|^2, the channel sums and y.a0c. The same number as `_error`, without the
        residual vector: one matrix-vector product instead of three (`_residual` where the terms cancel to
        fewer than ~4 significant float32 digits).
        """
        np.subtract(b.sample.reshape(-1), lv.a0, out=b.y)
        np.matmul(lv.G if G is None else G, b.y, out=b.g)
        b.g_fresh = G is None
        return Fitter._fused_error(lv, b)

    @staticmethod
    def _fused_error(lv: PreparedLevel, b: _LevelBuffers) -> float:
        """The fit error from b.y (samples - a0) and its product b.g = G y (see `_fused`)."""
        yy = float(np.dot(b.y, b.y))
        n_pix = lv.warp.n_pixels
        sums = b.g[lv.g_sums]
        ya, yw = float(b.g[lv.g_a0]), float(b.g[lv.g_a0 + 1])
        length = n_pix * lv.channels
        spread2 = max(yy - float(np.dot(sums, sums)) / n_pix + 2.0 * ya + lv.a0c2, 0.0) / length
        c = lv.a_scale / max(spread2 ** 0.5, 1e-3 * lv.a_scale)
        b.gain, b.exact = c, False
        u = b.g[lv.g_u]
        proj2 = max(yy - float(np.dot(u, u)), 0.0)
        terms = (c * c * proj2, 2.0 * c * (c - 1.0) * yw, (c - 1.0) ** 2 * lv.ww)
        r2 = sum(terms)
        if r2 < 1e-4 * (abs(terms[0]) + abs(terms[1]) + terms[2]):  # float32 digits lost (a flat patch: c >> 1)
            b.exact = True
            return Fitter._residual(lv, b)
        return float(np.sqrt(r2 / length) / lv.a_scale)

    def residual(self, level: int, img: np.ndarray, shape: np.ndarray) -> tuple[np.ndarray, float]:
        """The project-out residual (a view of the level's buffer) and fit error of a level-canvas shape."""
        b = self.bufs[level]
        b.shape[...] = shape
        err = self._error(self.levels[level], b, img)
        return b.resid, err


def restarts(shape: np.ndarray, scale: float = 0.08, shift: float = 0.06) -> np.ndarray:
    """shape (n, 2) and 6 copies (7, n, 2): scaled by 1 -/+ scale about its centre, moved -/+ shift of its width
    along x and y (the spread of a detector box's start about the face)."""
    c = shape.mean(0)
    w = float(np.ptp(shape[:, 0]))
    out = [shape, (shape - c) * (1 - scale) + c, (shape - c) * (1 + scale) + c]
    out += [shape + d for d in np.array([[-1, 0], [1, 0], [0, -1], [0, 1]]) * shift * w]
    return np.stack(out)


def perturb(shape: np.ndarray, sigma: float, rng: np.random.Generator, size: float | None = None) -> np.ndarray:
    """Shape (n, 2) moved by a random similarity: rotation, scale and translation of ~sigma of the face size."""
    c = shape.mean(0)
    size = size or float(np.sqrt(np.prod(np.ptp(shape, axis=0))))
    ang = rng.normal(0, sigma)
    sc = 1 + rng.normal(0, sigma)
    t = rng.normal(0, sigma * size, 2)
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    return (shape - c) @ R.T * sc + c + t
