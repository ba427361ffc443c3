"""Multi-view triangulation of landmarks, vectorised over frames and points.

Pixels are first undistorted to ideal normalised coordinates, then every point is solved linearly from all
the views that see it (the DLT rows x P3 - P1, y P3 - P2 of Hartley & Zisserman, solved with the point's
homogeneous coordinate fixed to 1, which is exact for points in front of the cameras and lets the 3x3
normal equations be solved in closed form for millions of points at once). Optional Gauss-Newton steps then
minimise the reprojection error in (ideal) pixels. With three or more views, the view whose reprojection
error is far above the others is dropped and the point re-solved. A point seen by fewer than two views,
or marked absent (NaN) in 2D, never produces 3D: it stays NaN and is counted.

Shapes: cameras V; uv (V, ..., 2) pixels with NaN where a landmark is absent; results (..., 3) mm world.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from geometry.camera import Camera, distort, undistort_xy

CHUNK = 8192  # points solved together: large enough to vectorise, small enough to stay in cache


@dataclass
class Triangulation:
    """Result of triangulating (..., ) points from V views.

    points_mm (..., 3) world (NaN where not reconstructed); reproj_err_px (...) RMS over the views used;
    view_err_px (V, ...) per-view error (NaN for views not seen); views (...) uint8 bit mask of views used
    (bit v = camera v); counts: points total, reconstructed, missing (seen by no view), single_view,
    rejected_views (outlier views dropped), behind_camera.
    """

    points_mm: np.ndarray
    reproj_err_px: np.ndarray
    view_err_px: np.ndarray
    views: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)


def _extrinsics(cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stacked R (V,3,3), t (V,3) and per-view focal lengths (V,2) in px."""
    R = np.stack([c.R for c in cameras])
    t = np.stack([c.t for c in cameras])
    f = np.stack([[c.K[0, 0], c.K[1, 1]] for c in cameras])
    return R, t, f


_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the 6 distinct entries of a symmetric 3x3


def _outer_sym(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The 6 distinct entries (V, 6) of (a b^T + b a^T) / 2 for row vectors a, b (V, 3) (a a^T when a is b)."""
    return np.stack([(a[:, j] * b[:, k] + b[:, j] * a[:, k]) * 0.5 for j, k in _SYM], -1)


def _solve_sym(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve 3x3 symmetric systems given as their 6 distinct entries m (6, N) (_SYM order) and right-hand
    sides b (3, N), by the adjugate (closed form) -> (N, 3); NaN where singular."""
    m00, m01, m02, m11, m12, m22 = m
    A0 = m11 * m22 - m12 * m12
    A1 = m02 * m12 - m01 * m22
    A2 = m01 * m12 - m02 * m11
    B1 = m00 * m22 - m02 * m02
    B2 = m01 * m02 - m00 * m12
    C2 = m00 * m11 - m01 * m01
    det = m00 * A0 + m01 * A1 + m02 * A2
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(det) > 1e-300, det, np.nan)
    b0, b1, b2 = b
    return np.stack([(A0 * b0 + A1 * b1 + A2 * b2) * inv, (A1 * b0 + B1 * b1 + B2 * b2) * inv,
                     (A2 * b0 + B2 * b1 + C2 * b2) * inv], axis=-1)


def linear(R: np.ndarray, t: np.ndarray, x: np.ndarray, y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Linear (DLT, w=1) triangulation from ideal normalised coords x, y (V, N) with view weights w (V, N).

    x, y must be finite: put any value (e.g. 0) where a view does not see the point and give it weight 0.
    R (V,3,3), t (V,3) are the cameras' world->camera extrinsics. Returns (N, 3); NaN where the system is
    singular (fewer than two views with non-zero weight). The rows x P3 - P1 and y P3 - P2 give normal
    equations that are, per view, fixed matrices of R, t weighted by w (x^2 + y^2), w x, w y and w, so all
    points accumulate in one matrix product.
    """
    V, N = w.shape
    r0, r1, r2 = R[:, 0], R[:, 1], R[:, 2]
    t0, t1, t2 = t[:, 0:1], t[:, 1:2], t[:, 2:3]
    F = np.empty((4, V, N))
    np.multiply(w, x, out=F[1])
    np.multiply(w, y, out=F[2])
    F[3] = w
    np.add(F[1] * x, F[2] * y, out=F[0])
    C = np.concatenate([
        np.hstack([_outer_sym(r2, r2), -t2 * r2]),
        np.hstack([-2 * _outer_sym(r2, r0), t0 * r2 + t2 * r0]),
        np.hstack([-2 * _outer_sym(r2, r1), t1 * r2 + t2 * r1]),
        np.hstack([_outer_sym(r0, r0) + _outer_sym(r1, r1), -(t0 * r0 + t1 * r1)]),
    ])  # (4V, 9)
    S = C.T @ F.reshape(4 * V, N)
    return _solve_sym(S[:6], S[6:])


def refine(R: np.ndarray, t: np.ndarray, f: np.ndarray, x: np.ndarray, y: np.ndarray, w: np.ndarray,
           X: np.ndarray, iterations: int = 2) -> np.ndarray:
    """Gauss-Newton refinement of points X (N,3) minimising the reprojection error in ideal pixels.

    Per view the Jacobian rows are (f/z) (R_0 - u R_2) and (f/z) (R_1 - v R_2), so the normal equations are
    fixed matrices of R weighted by per-point scalars and accumulate in two matrix products (as `linear`).
    """
    V, N = w.shape
    r0, r1, r2 = R[:, 0], R[:, 1], R[:, 2]
    fx2, fy2 = f[:, 0:1] ** 2, f[:, 1:2] ** 2
    CH = np.concatenate([_outer_sym(r0, r0), -2 * _outer_sym(r0, r2), _outer_sym(r1, r1),
                         -2 * _outer_sym(r1, r2), _outer_sym(r2, r2)])  # (5V, 6)
    Cg = np.concatenate([r0, r1, r2])  # (3V, 3)
    Rf = R.reshape(3 * V, 3)
    H = np.empty((5, V, N))
    g = np.empty((3, V, N))
    for _ in range(iterations):
        with np.errstate(divide="ignore", invalid="ignore"):  # unsolved points (NaN) stay NaN, silently
            Xc = (Rf @ X.T).reshape(V, 3, N) + t[:, :, None]  # (V, 3, N)
            iz = 1.0 / Xc[:, 2]
            u = Xc[:, 0] * iz
            v = Xc[:, 1] * iz
            wz = w * iz
            np.multiply(wz * iz, fx2, out=H[0])  # w (fx/z)^2
            np.multiply(wz * iz, fy2, out=H[2])  # w (fy/z)^2
            np.multiply(H[0], u, out=H[1])
            np.multiply(H[2], v, out=H[3])
            np.add(H[1] * u, H[3] * v, out=H[4])
            np.multiply(wz * fx2, x - u, out=g[0])  # w (fx/z) times the residual in ideal px fx (x - u)
            np.multiply(wz * fy2, y - v, out=g[1])
            np.negative(g[0] * u + g[1] * v, out=g[2])
            step = _solve_sym(CH.T @ H.reshape(5 * V, N), Cg.T @ g.reshape(3 * V, N))
        X = X + np.where(np.isfinite(step), step, 0.0)
    return X


def _project(R: np.ndarray, t: np.ndarray, K: np.ndarray, dist: np.ndarray,
             X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distorted pixels u, v (V, N) of points X (N, 3) in every view at once (Camera.project, batched):
    R (V,3,3), t (V,3), K (V,3,3), dist (V,5)."""
    V = len(R)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # unsolved points (NaN) stay NaN
        Xc = (R.reshape(3 * V, 3) @ X.T).reshape(V, 3, -1) + t[:, :, None]
        iz = 1.0 / Xc[:, 2]
        d = distort(np.stack([Xc[:, 0] * iz, Xc[:, 1] * iz], -1), dist[:, None, :])  # (V, 1, 5): per view
    u = K[:, 0, 0, None] * d[..., 0] + K[:, 0, 1, None] * d[..., 1] + K[:, 0, 2, None]
    v = K[:, 1, 1, None] * d[..., 1] + K[:, 1, 2, None]
    return u, v


def view_errors(cameras: Sequence[Camera], uv: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Reprojection error (V, N) in px of points X (N,3) against uv (V, N, 2), with full distortion."""
    R, t, _ = _extrinsics(cameras)
    K = np.stack([c.K for c in cameras])
    dist = np.stack([c.dist[:5] for c in cameras])
    u, v = _project(R, t, K, dist, X)
    return np.hypot(u - uv[..., 0], v - uv[..., 1])


def triangulate(cameras: Sequence[Camera], uv: np.ndarray, *, refine_iterations: int = 1,
                outlier_px: float = 4.0, outlier_ratio: float = 3.0,
                weights: np.ndarray | None = None) -> Triangulation:
    """Triangulate landmarks seen in V views: uv (V, ..., 2) pixels, NaN where absent -> Triangulation.

    refine_iterations: Gauss-Newton steps after the linear solve (0 = linear only).
    Outlier views (only with >= 3 views): when a point's worst view error exceeds `outlier_px`, the view whose
    removal makes the rest `outlier_ratio` times more consistent is dropped and the point re-solved.
    weights: relative weights of the views' observations, broadcastable from the front to uv.shape[:-1] (e.g.
    (V,) per view or (V, frames) per view and frame; 1/σ² of their noise); None: all equal.
    """
    uv = np.asarray(uv, float)
    V = len(cameras)
    if uv.shape[0] != V or uv.shape[-1] != 2:
        raise ValueError(f"uv must be (V={V}, ..., 2), got {uv.shape}")
    if not 1 <= V <= 8:
        raise ValueError("between 1 and 8 views (view masks are uint8)")
    lead = uv.shape[1:-1]
    flat = uv.reshape(V, -1, 2)
    N = flat.shape[1]
    wflat = None
    if weights is not None:
        w = np.asarray(weights, float)
        w = w.reshape(w.shape + (1,) * (uv.ndim - 1 - w.ndim))
        wflat = np.broadcast_to(w, uv.shape[:-1]).reshape(V, -1)
    X = np.empty((N, 3))
    rms = np.empty(N)
    err = np.empty((V, N))
    bits = np.empty(N, np.uint8)
    counts = dict.fromkeys(("points", "reconstructed", "missing", "single_view", "rejected_views",
                            "behind_camera"), 0)
    for lo in range(0, N, CHUNK):  # chunks keep the working arrays in cache
        sl = slice(lo, lo + CHUNK)
        X[sl], rms[sl], err[:, sl], bits[sl], c = _chunk(cameras, flat[:, sl], refine_iterations,
                                                         outlier_px, outlier_ratio,
                                                         None if wflat is None else wflat[:, sl])
        for k, v in c.items():
            counts[k] += v
    return Triangulation(X.reshape(lead + (3,)), rms.reshape(lead), err.reshape((V,) + lead),
                         bits.reshape(lead), counts)


def _chunk(cameras: Sequence[Camera], flat: np.ndarray, refine_iterations: int, outlier_px: float,
           outlier_ratio: float, weights: np.ndarray | None = None,
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    """Triangulate one chunk of points flat (V, N, 2): points, rms, per-view error, view bits, counts."""
    V = len(cameras)
    R, t, f = _extrinsics(cameras)
    K = np.stack([c.K for c in cameras])[:, :, :, None]
    yd = (flat[..., 1] - K[:, 1, 2]) / K[:, 1, 1]  # distorted normalised coordinates (V, N), all views at once
    xd = (flat[..., 0] - K[:, 0, 2] - K[:, 0, 1] * yd) / K[:, 0, 0]
    seen = np.isfinite(xd) & np.isfinite(yd)  # (V, N)
    x, y = np.where(seen, xd, 0.0), np.where(seen, yd, 0.0)  # unseen views: any value, weight 0
    for v, c in enumerate(cameras):  # view by view: scalar coefficients, arrays that stay in cache
        x[v], y[v] = undistort_xy(x[v], y[v], c.dist)
    w = seen.astype(float) if weights is None else np.where(seen, weights, 0.0)
    nseen = seen.sum(0)
    X = _solve(R, t, f, x, y, w, refine_iterations)
    err = view_errors(cameras, flat, X)  # NaN where the view does not see the point
    used = seen
    rejected = 0
    if V >= 3:
        drop = _leave_one_out(cameras, R, t, f, flat, x, y, w, err, refine_iterations,
                              outlier_px, outlier_ratio)
        rejected = int(drop.sum())
        if rejected:
            cols = drop.any(0)
            w2 = np.where(drop[:, cols], 0.0, w[:, cols])
            X[cols] = _solve(R, t, f, x[:, cols], y[:, cols], w2, refine_iterations)
            w[:, cols] = w2
            err[:, cols] = view_errors(cameras, flat[:, cols], X[cols])
            used = w > 0
    nused = used.sum(0) if rejected else nseen
    with np.errstate(invalid="ignore"):
        depth = (X @ R[:, 2].T).T + t[:, 2:3]  # NaN points compare False
    behind = (used & (depth <= 0)).any(0) & (nused >= 2)
    ok = (nused >= 2) & np.isfinite(X).all(-1) & ~behind
    X[~ok] = np.nan
    keep = used & ok
    err = np.where(keep, err, np.nan)
    sq = np.where(keep, err * err, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(ok, np.sqrt(sq.sum(0) / nused), np.nan)
    bits = np.packbits(keep, axis=0, bitorder="little")[0]  # bit v = camera v (V <= 8)
    counts = {
        "points": int(ok.size), "reconstructed": int(ok.sum()), "missing": int((nseen == 0).sum()),
        "single_view": int((nseen == 1).sum()), "rejected_views": rejected,
        "behind_camera": int(behind.sum()),
    }
    return X, rms, err, bits, counts


def _solve(R: np.ndarray, t: np.ndarray, f: np.ndarray, x: np.ndarray, y: np.ndarray, w: np.ndarray,
           refine_iterations: int) -> np.ndarray:
    """Linear solve, weighted to ideal-pixel units, followed by optional Gauss-Newton refinement."""
    wf = w * (f.mean(1) ** 2)[:, None]
    X = linear(R, t, x, y, wf)
    if refine_iterations > 0:
        X = refine(R, t, f, x, y, w, X, refine_iterations)
    return X


def _leave_one_out(cameras: Sequence[Camera], R: np.ndarray, t: np.ndarray, f: np.ndarray, flat: np.ndarray,
                   x: np.ndarray, y: np.ndarray, w: np.ndarray, err: np.ndarray, refine_iterations: int,
                   outlier_px: float, ratio: float) -> np.ndarray:
    """(V, N) mask of one view to drop per point: for points seen by >= 3 views whose worst error exceeds
    `outlier_px`, re-solve without each view in turn; drop the view whose removal leaves the most consistent
    remainder, if that remainder's worst error is `ratio` times smaller than before."""
    V, N = w.shape
    drop = np.zeros((V, N), bool)
    seen = w > 0
    worst = np.where(seen, err, 0.0).max(0, initial=0.0)  # NaN (no point) compares False below
    cand = np.nonzero((seen.sum(0) >= 3) & (worst > outlier_px))[0]
    if cand.size == 0:
        return drop
    scores = np.full((V, cand.size), np.inf)
    for v in range(V):
        wv = w[:, cand].copy()
        wv[v] = 0.0
        Xv = _solve(R, t, f, x[:, cand], y[:, cand], wv, refine_iterations)
        ev = np.where(wv > 0, view_errors(cameras, flat[:, cand], Xv), np.nan)
        with np.errstate(invalid="ignore"):
            sc = np.nanmax(ev, axis=0, initial=0.0)
        scores[v] = np.where((w[v, cand] > 0) & np.isfinite(sc), sc, np.inf)
    best = np.argmin(scores, axis=0)
    best_score = scores[best, np.arange(cand.size)]
    ok = best_score * ratio < worst[cand]
    drop[best[ok], cand[ok]] = True
    return drop


def triangulate_pair(cam_a: Camera, cam_b: Camera, uv_a: np.ndarray, uv_b: np.ndarray,
                     refine_iterations: int = 2) -> Triangulation:
    """Two-view triangulation of uv_a, uv_b (..., 2) pixels (a stereo pair, as thesis Fig. 3.9)."""
    return triangulate([cam_a, cam_b], np.stack([uv_a, uv_b]), refine_iterations=refine_iterations)
