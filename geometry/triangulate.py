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

from geometry.camera import Camera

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


def _solve3(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve batched symmetric 3x3 systems M x = b by the adjugate (closed form); NaN if singular."""
    a, bb, c = M[..., 0, 0], M[..., 0, 1], M[..., 0, 2]
    e, f, i = M[..., 1, 1], M[..., 1, 2], M[..., 2, 2]
    A0 = e * i - f * f
    A1 = c * f - bb * i
    A2 = bb * f - c * e
    B1 = a * i - c * c
    B2 = bb * c - a * f
    C2 = a * e - bb * bb
    det = a * A0 + bb * A1 + c * A2
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(det) > 1e-300, det, np.nan)
    x0 = (A0 * b[..., 0] + A1 * b[..., 1] + A2 * b[..., 2]) * inv
    x1 = (A1 * b[..., 0] + B1 * b[..., 1] + B2 * b[..., 2]) * inv
    x2 = (A2 * b[..., 0] + B2 * b[..., 1] + C2 * b[..., 2]) * inv
    return np.stack([x0, x1, x2], axis=-1)


def _extrinsics(cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stacked R (V,3,3), t (V,3) and per-view focal lengths (V,2) in px."""
    R = np.stack([c.R for c in cameras])
    t = np.stack([c.t for c in cameras])
    f = np.stack([[c.K[0, 0], c.K[1, 1]] for c in cameras])
    return R, t, f


def _sym_accumulate(rows: list[tuple[np.ndarray, np.ndarray]],
                    w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations from weighted rows: sum_v w (a a^T) (N,3,3) and sum_v w a c (N,3).

    rows: (a, c) pairs with a (3, V, N) the coefficient vector and c (V, N) the right-hand side.
    """
    N = w.shape[1]
    M = np.empty((N, 3, 3))
    b = np.zeros((N, 3))
    for j in range(3):
        for k in range(j, 3):
            val = sum((w * a[j] * a[k]).sum(0) for a, _ in rows)
            M[:, j, k] = val
            M[:, k, j] = val
        b[:, j] = sum((w * a[j] * c).sum(0) for a, c in rows)
    return M, b


def linear(R: np.ndarray, t: np.ndarray, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Linear (DLT, w=1) triangulation from ideal normalised coords xy (V, N, 2) with view weights w (V, N).

    xy must be finite: put any value (e.g. 0) where a view does not see the point and give it weight 0.

    R (V,3,3), t (V,3) are the cameras' world->camera extrinsics. Returns (N, 3); NaN where the system is
    singular (fewer than two views with non-zero weight).
    """
    x = xy[..., 0]  # (V, N), zeros where unseen (weight 0)
    y = xy[..., 1]
    Rv = R.transpose(1, 2, 0)[..., None]  # (3 rows, 3 cols, V, 1)
    tv = t.T[..., None]  # (3, V, 1)
    # rows x P3 - P1 and y P3 - P2: coefficient 3-vectors and constants (moved to the right-hand side)
    a1 = x * Rv[2] - Rv[0]  # (3, V, N)
    a2 = y * Rv[2] - Rv[1]
    c1 = tv[0] - x * tv[2]
    c2 = tv[1] - y * tv[2]
    M, b = _sym_accumulate([(a1, c1), (a2, c2)], w)
    return _solve3(M, b)


def refine(R: np.ndarray, t: np.ndarray, f: np.ndarray, xy: np.ndarray, w: np.ndarray, X: np.ndarray,
           iterations: int = 2) -> np.ndarray:
    """Gauss-Newton refinement of points X (N,3) minimising the reprojection error in ideal pixels."""
    ox = xy[..., 0]
    oy = xy[..., 1]
    Rv = R.transpose(1, 2, 0)[..., None]  # (3, 3, V, 1)
    tv = t.T[..., None]
    fx, fy = f[:, 0:1], f[:, 1:2]
    for _ in range(iterations):
        Xt = X.T[:, None, :]  # (3, 1, N)
        Xc = [Rv[i, 0] * Xt[0] + Rv[i, 1] * Xt[1] + Rv[i, 2] * Xt[2] + tv[i] for i in range(3)]  # 3 x (V, N)
        with np.errstate(divide="ignore", invalid="ignore"):
            iz = 1.0 / Xc[2]
        u = Xc[0] * iz
        v = Xc[1] * iz
        # d(u, v)/dX = (1/z) [[1, 0, -u], [0, 1, -v]] R, scaled by the focal lengths; residual in ideal px
        su, sv = iz * fx, iz * fy
        Ju = (Rv[0] - u * Rv[2]) * su  # (3, V, N)
        Jv = (Rv[1] - v * Rv[2]) * sv
        ru = (ox - u) * fx
        rv = (oy - v) * fy
        H, g = _sym_accumulate([(Ju, ru), (Jv, rv)], w)
        step = _solve3(H, g)
        X = X + np.where(np.isfinite(step), step, 0.0)
    return X


def undistort_normalised(xy_d: np.ndarray, dist: np.ndarray, tol: float = 1e-13,
                         max_iter: int = 30) -> np.ndarray:
    """Ideal normalised coordinates from distorted ones (..., 2): the fixed-point iteration of
    geometry.camera.undistort, stopped once every point moved less than `tol` (checked every 3 steps)."""
    k1, k2, p1, p2, k3 = np.asarray(dist, float)[:5]
    finite = np.isfinite(xy_d).all(-1)
    xd = np.where(finite, xy_d[..., 0], 0.0)
    yd = np.where(finite, xy_d[..., 1], 0.0)
    x, y = xd.copy(), yd.copy()
    if np.any(dist):
        for it in range(max_iter):
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xn = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / radial
            yn = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / radial
            done = it % 3 == 2 and max(np.abs(xn - x).max(initial=0.0), np.abs(yn - y).max(initial=0.0)) < tol
            x, y = xn, yn
            if done:
                break
    out = np.stack([x, y], axis=-1)
    out[~finite] = np.nan
    return out


def view_errors(cameras: Sequence[Camera], uv: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Reprojection error (V, N) in px of points X (N,3) against uv (V, N, 2), with full distortion."""
    return np.stack([np.linalg.norm(c.project(X) - uv[v], axis=-1) for v, c in enumerate(cameras)])


def triangulate(cameras: Sequence[Camera], uv: np.ndarray, *, refine_iterations: int = 1,
                outlier_px: float = 4.0, outlier_ratio: float = 3.0) -> Triangulation:
    """Triangulate landmarks seen in V views: uv (V, ..., 2) pixels, NaN where absent -> Triangulation.

    refine_iterations: Gauss-Newton steps after the linear solve (0 = linear only).
    Outlier views (only with >= 3 views): when a point's worst view error exceeds `outlier_px`, the view whose
    removal makes the rest `outlier_ratio` times more consistent is dropped and the point re-solved.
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
    X = np.empty((N, 3))
    rms = np.empty(N)
    err = np.empty((V, N))
    bits = np.empty(N, np.uint8)
    counts = dict.fromkeys(("points", "reconstructed", "missing", "single_view", "rejected_views",
                            "behind_camera"), 0)
    for lo in range(0, N, CHUNK):  # chunks keep the working arrays in cache
        sl = slice(lo, lo + CHUNK)
        X[sl], rms[sl], err[:, sl], bits[sl], c = _chunk(cameras, flat[:, sl], refine_iterations,
                                                         outlier_px, outlier_ratio)
        for k, v in c.items():
            counts[k] += v
    return Triangulation(X.reshape(lead + (3,)), rms.reshape(lead), err.reshape((V,) + lead),
                         bits.reshape(lead), counts)


def _chunk(cameras: Sequence[Camera], flat: np.ndarray, refine_iterations: int, outlier_px: float,
           outlier_ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    """Triangulate one chunk of points flat (V, N, 2): points, rms, per-view error, view bits, counts."""
    V = len(cameras)
    xy = np.stack([undistort_normalised(c.pixels_to_normalised(flat[v]), c.dist)
                   for v, c in enumerate(cameras)])
    seen = np.isfinite(xy).all(-1)  # (V, N)
    xy = np.where(seen[..., None], xy, 0.0)  # unseen views carry weight 0
    R, t, f = _extrinsics(cameras)
    w = seen.astype(float)
    nseen = seen.sum(0)
    X = _solve(R, t, f, xy, w, refine_iterations)
    err = np.where(seen, view_errors(cameras, flat, X), np.nan)
    rejected = 0
    if V >= 3:
        drop = _leave_one_out(cameras, R, t, f, flat, xy, w, err, refine_iterations,
                              outlier_px, outlier_ratio)
        rejected = int(drop.sum())
        if rejected:
            cols = drop.any(0)
            w2 = np.where(drop[:, cols], 0.0, w[:, cols])
            X[cols] = _solve(R, t, f, xy[:, cols], w2, refine_iterations)
            w[:, cols] = w2
            err[:, cols] = np.where(w2 > 0, view_errors(cameras, flat[:, cols], X[cols]), np.nan)
    used = w > 0
    nused = used.sum(0)
    depth = (np.where(np.isfinite(X), X, 0.0) @ R[:, 2].T).T + t[:, 2:3]
    behind = (used & (depth <= 0)).any(0) & (nused >= 2)
    ok = (nused >= 2) & np.isfinite(X).all(-1) & ~behind
    X[~ok] = np.nan
    err = np.where(ok[None] & used, err, np.nan)
    sq = np.where(used, err, 0.0) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(ok, np.sqrt(sq.sum(0) / nused), np.nan)
    mask = (used & ok[None]).astype(np.uint8)
    bits = (mask * (1 << np.arange(V, dtype=np.uint8))[:, None]).sum(0).astype(np.uint8)
    counts = {
        "points": int(ok.size), "reconstructed": int(ok.sum()), "missing": int((nseen == 0).sum()),
        "single_view": int((nseen == 1).sum()), "rejected_views": rejected,
        "behind_camera": int(behind.sum()),
    }
    return X, rms, err, bits, counts


def _solve(R: np.ndarray, t: np.ndarray, f: np.ndarray, xy: np.ndarray, w: np.ndarray,
           refine_iterations: int) -> np.ndarray:
    """Linear solve, weighted to ideal-pixel units, followed by optional Gauss-Newton refinement."""
    wf = w * (f.mean(1) ** 2)[:, None]
    X = linear(R, t, xy, wf)
    if refine_iterations > 0:
        X = refine(R, t, f, xy, w, X, refine_iterations)
    return X


def _leave_one_out(cameras: Sequence[Camera], R: np.ndarray, t: np.ndarray, f: np.ndarray, flat: np.ndarray,
                   xy: np.ndarray, w: np.ndarray, err: np.ndarray, refine_iterations: int,
                   outlier_px: float, ratio: float) -> np.ndarray:
    """(V, N) mask of one view to drop per point: for points seen by >= 3 views whose worst error exceeds
    `outlier_px`, re-solve without each view in turn; drop the view whose removal leaves the most consistent
    remainder, if that remainder's worst error is `ratio` times smaller than before."""
    V, N = w.shape
    drop = np.zeros((V, N), bool)
    with np.errstate(invalid="ignore"):
        worst = np.nanmax(np.where(w > 0, err, np.nan), axis=0, initial=0.0)
    cand = np.nonzero(((w > 0).sum(0) >= 3) & (worst > outlier_px))[0]
    if cand.size == 0:
        return drop
    scores = np.full((V, cand.size), np.inf)
    for v in range(V):
        wv = w[:, cand].copy()
        wv[v] = 0.0
        Xv = _solve(R, t, f, xy[:, cand], wv, refine_iterations)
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
