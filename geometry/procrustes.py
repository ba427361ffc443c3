"""Ordinary and generalised Procrustes alignment of point sets, batched over leading axes, any dimension D.

Convention: points are rows, shape (..., M, D). A similarity (R, s, t) maps a point x to s * R @ x + t, so
`apply(R, s, t, pts)` returns s * pts @ R^T + t (the same column-vector convention as Camera: R X + t).
`align(src, dst)` finds the (R, s, t) minimising sum_i w_i |dst_i - (s R src_i + t)|^2 with det(R) = +1
(reflections are never returned), by one batched SVD of the D x D cross-covariances (Kabsch / Umeyama).
Points with NaN in either set get zero weight, so missing landmarks simply drop out of the fit.
"""

from __future__ import annotations

import numpy as np


def _weights(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    """Per-point weights (..., M), zero where either point set has a NaN coordinate."""
    valid = ~(np.isnan(src).any(-1) | np.isnan(dst).any(-1))
    w = np.ones(valid.shape) if weights is None else np.broadcast_to(np.asarray(weights, float), valid.shape)
    return np.where(valid, w, 0.0)


def align(src: np.ndarray, dst: np.ndarray, scale: bool = False,
          weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best rotation R (..., D, D), scale s (...,) and translation t (..., D) taking src onto dst.

    src, dst: (..., M, D), broadcastable leading axes. scale=False fixes s = 1 (rigid fit).
    weights: optional (..., M) non-negative point weights. A batch item with fewer than D valid points
    (or zero total weight) yields NaN results rather than an arbitrary answer.
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    src, dst = np.broadcast_arrays(src, dst)
    D = src.shape[-1]
    w = _weights(src, dst, weights)
    wsum = w.sum(-1)
    wn = w / np.where(wsum > 0, wsum, 1.0)[..., None]
    s0 = np.nan_to_num(src)
    d0 = np.nan_to_num(dst)
    mu_s = (wn[..., None, :] @ s0)[..., 0, :]
    mu_d = (wn[..., None, :] @ d0)[..., 0, :]
    on = (w > 0)[..., None]
    sc = (s0 - mu_s[..., None, :]) * on
    dc = (d0 - mu_d[..., None, :]) * on
    cov = np.swapaxes(dc * wn[..., None], -1, -2) @ sc  # (..., D, D): sum w dst_c src_c^T
    R = rotation_from_covariance(cov)
    if scale:
        var_s = (wn * np.sum(sc * sc, axis=-1)).sum(-1)
        s = np.sum(R * cov, axis=(-1, -2)) / np.where(var_s > 0, var_s, np.nan)  # trace(R^T cov) / var
    else:
        s = np.ones(cov.shape[:-2])
    t = mu_d - s[..., None] * (R @ mu_s[..., None])[..., 0]
    bad = ((w > 0).sum(-1) < D) | (wsum <= 0)
    if np.any(bad):
        R = np.where(bad[..., None, None], np.nan, R)
        s = np.where(bad, np.nan, s)
        t = np.where(bad[..., None], np.nan, t)
    return R, s, t


def rotation_from_covariance(cov: np.ndarray) -> np.ndarray:
    """The proper rotation R maximising trace(R^T cov) for cross-covariances (..., D, D) (Kabsch).

    D = 2: closed form. D = 3: the polar factor by scaled Newton iteration (vectorised; exact whenever
    det(cov) > 0), falling back to one batched SVD with the reflection fix for the other items. Else SVD.
    """
    cov = np.asarray(cov, float)
    D = cov.shape[-1]
    if D == 2:
        a = np.arctan2(cov[..., 1, 0] - cov[..., 0, 1], cov[..., 0, 0] + cov[..., 1, 1])
        c, s = np.cos(a), np.sin(a)
        return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    if D == 3:
        flat = cov.reshape(-1, 3, 3)
        R, ok = _polar3(flat)
        if not ok.all():
            R[~ok] = _kabsch_svd(flat[~ok])
        return R.reshape(cov.shape)
    return _kabsch_svd(cov)


def _kabsch_svd(cov: np.ndarray) -> np.ndarray:
    """Kabsch rotation by SVD with the reflection fix (any D, batched)."""
    U, S, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U @ Vt))
    sign = np.where(sign == 0, 1.0, sign)
    corr = np.ones(S.shape)
    corr[..., -1] = sign
    return (U * corr[..., None, :]) @ Vt


def _polar3(cov: np.ndarray, iters: int = 30, tol: float = 1e-14) -> tuple[np.ndarray, np.ndarray]:
    """Orthogonal polar factor of (N, 3, 3) by scaled Newton X <- (g X + X^-T / g) / 2; ok marks items with a
    well-conditioned positive determinant that converged (their polar factor is the Kabsch rotation)."""
    norm = np.sqrt(np.sum(cov * cov, axis=(-1, -2)))
    X = cov / np.where(norm > 0, norm, 1.0)[:, None, None]
    det0 = np.linalg.det(X)
    ok = det0 > 1e-9
    X = np.where(ok[:, None, None], X, np.eye(3))
    for _ in range(iters):
        a, b, c = X[:, 0, 0], X[:, 0, 1], X[:, 0, 2]
        d, e, f = X[:, 1, 0], X[:, 1, 1], X[:, 1, 2]
        g, h, i = X[:, 2, 0], X[:, 2, 1], X[:, 2, 2]
        cof = np.stack([np.stack([e * i - f * h, f * g - d * i, d * h - e * g], -1),
                        np.stack([c * h - b * i, a * i - c * g, b * g - a * h], -1),
                        np.stack([b * f - c * e, c * d - a * f, a * e - b * d], -1)], -2)  # = det X^-T
        det = a * cof[:, 0, 0] + b * cof[:, 0, 1] + c * cof[:, 0, 2]
        gam = np.abs(det) ** (-1.0 / 3.0)
        Xn = 0.5 * (gam[:, None, None] * X + cof / (gam * det)[:, None, None])
        delta = np.abs(Xn - X).max()
        X = Xn
        if delta < tol:
            break
    ok &= np.abs(X @ np.swapaxes(X, -1, -2) - np.eye(3)).max(axis=(-1, -2)) < 1e-10
    return X, ok


def apply(R: np.ndarray, s: np.ndarray | float, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply the similarity x -> s R x + t to points (..., M, D); R (..., D, D), s (...,), t (..., D)."""
    s = np.asarray(s, float)
    rotated = np.asarray(pts, float) @ np.swapaxes(R, -1, -2)
    return s[..., None, None] * rotated + np.asarray(t)[..., None, :]


def invert(R: np.ndarray, s: np.ndarray | float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse similarity of (R, s, t): x -> (1/s) R^T (x - t)."""
    s = np.asarray(s, float)
    Rt = np.swapaxes(R, -1, -2)
    si = 1.0 / s
    ti = -si[..., None] * (Rt @ np.asarray(t, float)[..., None])[..., 0]
    return Rt, si, ti


def align_points(src: np.ndarray, dst: np.ndarray, scale: bool = False,
                 weights: np.ndarray | None = None) -> np.ndarray:
    """src (..., M, D) brought onto dst by the best similarity (or rigid motion when scale=False)."""
    R, s, t = align(src, dst, scale=scale, weights=weights)
    return apply(R, s, t, src)


def generalised(shapes: np.ndarray, scale: bool = True, iters: int = 100,
                tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Generalised Procrustes analysis of N shapes (N, M, D) -> (aligned (N, M, D), mean (M, D)).

    Every shape is aligned to the current mean, the mean is recomputed, and the mean's gauge (position,
    orientation and, with scale=True, size) is pinned to the first shape centred at the origin, so the
    result lives in the first shape's frame and units. Stops when the mean moves less than `tol`
    (RMS per point, in the input's units) or after `iters` rounds. NaN points drop out of each fit.
    """
    shapes = np.asarray(shapes, float)
    if shapes.ndim != 3 or shapes.shape[0] < 1:
        raise ValueError(f"generalised Procrustes needs shapes of shape (N, M, D), got {shapes.shape}")
    ref = shapes[0] - np.nanmean(shapes[0], axis=0)
    mean = ref.copy()
    aligned = shapes
    for _ in range(max(1, iters)):
        aligned = align_points(shapes, mean[None], scale=scale)
        new_mean = np.nanmean(aligned, axis=0)
        new_mean = align_points(new_mean, ref, scale=scale)
        change = np.sqrt(np.nanmean(np.sum((new_mean - mean) ** 2, axis=-1)))
        mean = new_mean
        if change < tol:
            break
    aligned = align_points(shapes, mean[None], scale=scale)
    return aligned, mean
