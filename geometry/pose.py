"""Rigid head pose versus facial deformation, from a sequence of 3D shapes (thesis §3.7.3).

A neutral reference is the temporal mean of a span of neutral frames, centred at the origin (Eq. 3.17-3.18).
Every frame is then aligned to it by ordinary Procrustes on a few least-deforming ("stable") points,
rotation and translation only: shape_f ~ R_f @ reference + t_f. R_f is reported as Euler angles (nod about x,
yaw about y, roll about z, degrees; geometry.rotations, Eq. 3.21), t_f in mm (where the reference's centroid
went), and the deformation is the shape brought back into the head frame: R_f^T (shape_f - t_f).

Shapes are (T, M, 3) in mm with NaN for points that were not reconstructed. One batched SVD covers all frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from geometry.errors import InputError
from geometry.procrustes import align, apply
from geometry.rotations import matrix_to_euler

# 0-based iBUG 68-point indices of the default stable set: the thesis' least-deforming sites, the nose bridge
# (27, 28) and inner eye corners (39, 42), plus the rest of the nasal ridge (29, 30) and the outer eye corners
# (36, 45), which barely move in speech and widen the base so 2D tracking noise tilts the fit half as much.
IBUG68_STABLE = (27, 28, 29, 30, 36, 39, 42, 45)


@dataclass
class HeadPose:
    """Result of the separation for T frames of M points.

    rotation (T,3,3) head->world; angles_deg (T,3) nod, yaw, roll; translation_mm (T,3); deformation_mm
    (T,M,3) head frame; stable_residual_mm (T,) RMS misfit of the stable points after alignment;
    valid (T,) frames with a pose; counts: frames, posed, no_pose (too few stable points).
    """

    rotation: np.ndarray
    angles_deg: np.ndarray
    translation_mm: np.ndarray
    deformation_mm: np.ndarray
    stable_residual_mm: np.ndarray
    valid: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def pose6(self) -> np.ndarray:
        """(T, 6): nod, yaw, roll (deg), tx, ty, tz (mm) — the store's /pose layout."""
        return np.concatenate([self.angles_deg, self.translation_mm], axis=-1)


def _check_shapes(shapes: np.ndarray) -> np.ndarray:
    """Shapes as float (T, M, 3), or a clear error."""
    shapes = np.asarray(shapes, float)
    if shapes.ndim != 3 or shapes.shape[-1] != 3:
        raise InputError(f"shapes must be a T x M x 3 array of points in mm, got shape {shapes.shape}")
    return shapes


def neutral_reference(shapes: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Neutral reference (M, 3): the mean of frames [start, stop) centred at the origin (Eq. 3.17-3.18).

    Raises InputError if the span is empty or out of range, or any of its frames misses a point, since a
    reference with holes would silently corrupt every pose computed from it.
    """
    shapes = _check_shapes(shapes)
    T = shapes.shape[0]
    if not 0 <= start < stop <= T:
        raise InputError(f"neutral span {start}:{stop} is not inside the {T} frames",
                         hint="choose START:END with 0 <= START < END <= number of frames")
    span = shapes[start:stop]
    holes = np.isnan(span).any(-1)
    if holes.any():
        frames = np.nonzero(holes.any(-1))[0] + start
        points = np.nonzero(holes.any(0))[0]
        raise InputError(
            f"neutral span {start}:{stop} has missing points in {len(frames)} frame(s) "
            f"(first frame {frames[0]}; points {points[:8].tolist()}{'...' if len(points) > 8 else ''})",
            hint="choose a span where every point was reconstructed, or use --reference auto")
    mean = span.mean(axis=0)
    return mean - mean.mean(axis=0)


def window_spread_mm(shapes: np.ndarray, length: int) -> np.ndarray:
    """RMS distance (mm) of the points from their window mean, for every window of `length` frames (T-L+1,).

    Windows containing a missing point are +inf. Computed with cumulative sums (vectorised).
    """
    shapes = _check_shapes(shapes)
    T = shapes.shape[0]
    if length < 1 or length > T:
        return np.full(0, np.inf)
    bad = np.isnan(shapes).any(axis=(1, 2))
    x = np.nan_to_num(shapes).reshape(T, -1)
    x = x - x[~bad].mean(0) if (~bad).any() else x
    c1 = np.vstack([np.zeros(x.shape[1]), np.cumsum(x, 0)])
    c2 = np.concatenate([[0.0], np.cumsum((x * x).sum(1))])
    cb = np.concatenate([[0], np.cumsum(bad)])
    s1 = c1[length:] - c1[:-length]
    s2 = c2[length:] - c2[:-length]
    var = (s2 - (s1 * s1).sum(1) / length) / (length * shapes.shape[1])
    spread = np.sqrt(np.maximum(var, 0.0))
    return np.where(cb[length:] - cb[:-length] > 0, np.inf, spread)


def suggest_neutral_span(shapes: np.ndarray, length: int = 10,
                         allowed: np.ndarray | None = None) -> tuple[int, int]:
    """The complete span of `length` frames with the least motion, optionally inside `allowed` (T,) frames
    (e.g. a neutral segment); raises InputError if no such span exists."""
    spread = window_spread_mm(shapes, length)
    if allowed is not None and spread.size:
        a = np.asarray(allowed, bool)
        ca = np.concatenate([[0], np.cumsum(~a)])
        spread = np.where(ca[length:] - ca[:-length] > 0, np.inf, spread)
    if spread.size == 0 or not np.isfinite(spread).any():
        raise InputError(f"no span of {length} consecutive frames with every point reconstructed",
                         hint="give the neutral span explicitly or use a shorter span")
    start = int(np.argmin(spread))
    return start, start + length


# -- stable points: still and well-conditioned ---------------------------------------------------------------
NOISE_FLOOR_MM = 0.05  # residual floor: ties between perfectly still points go to the better-spread set


@dataclass
class StableSet:
    """Suggested stable points and how good they are.

    indices: chosen point indices; residual_mm (M,): each point's RMS motion in the head frame after the
    iterative re-weighted alignment (the ranking, +inf for points seen in fewer than 3 frames); rigidity_mm:
    RMS misfit of the chosen points after aligning every frame on them; conditioning: largest / smallest
    eigenvalue of the chosen points' rotational inertia (1 = equally well fixed about every axis, inf =
    collinear); coverage: the chosen set's RMS lever arm about its weakest rotation axis over the whole
    shape's (1 = as spread as the whole face); predicted_deg: the rotation error their residuals predict.
    """

    indices: list[int]
    residual_mm: np.ndarray
    rigidity_mm: float
    conditioning: float
    coverage: float
    predicted_deg: float

    def summary(self) -> dict:
        """JSON-friendly description (for the CLI and the GUI)."""
        return {"stable": self.indices, "rigidity_mm": round(self.rigidity_mm, 4),
                "conditioning": round(self.conditioning, 3), "coverage": round(self.coverage, 3),
                "predicted_deg": round(self.predicted_deg, 4)}


def _inertia(p: np.ndarray, mask: np.ndarray | None = None, w: np.ndarray | None = None) -> np.ndarray:
    """Rotational inertia sum_i w_i (|q_i|^2 I - q_i q_i^T) (..., 3, 3) of the points p (..., n, 3) that
    `mask` (..., n) keeps, q about their centroid: how firmly those points pin a rotation about each axis."""
    m = np.ones(p.shape[:-1]) if mask is None else np.asarray(mask, float)
    c = (m[..., None, :] @ p) / np.maximum(m.sum(-1), 1.0)[..., None, None]
    q = (p - c) * m[..., None]
    w = m if w is None else w * m
    S = np.swapaxes(q * w[..., None], -1, -2) @ q
    return np.trace(S, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) - S


def rotation_conditioning(points_mm: np.ndarray) -> tuple[float, float]:
    """(condition number, weakest RMS lever arm in mm) of the rotation fixed by points (n, 3)."""
    p = np.asarray(points_mm, float)
    ev = np.linalg.eigvalsh(_inertia(p))
    cond = float(ev[-1] / ev[0]) if ev[0] > 1e-9 * max(ev[-1], 1e-300) else float("inf")
    return cond, float(np.sqrt(max(ev[0], 0.0) / len(p)))


def _predicted_error(p: np.ndarray, r_mm: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Linearised RMS rotation error (rad) about the worst axis of point sets p (..., n, 3) (those `mask`
    keeps) whose points move independently by r_mm (n,) RMS: sqrt(lambda_max(J^-1 W J^-1)), J the
    inertia and W the inertia weighted by the residuals' variance."""
    rr = np.hypot(np.where(np.isfinite(r_mm), r_mm, 0.0), NOISE_FLOOR_MM)
    J = _inertia(p, mask)
    W = _inertia(p, mask, np.broadcast_to(rr ** 2 / 3.0, p.shape[:-1]))
    ev, vec = np.linalg.eigh(J)
    ok = ev[..., 0] > 1e-9 * ev[..., -1]
    inv = (vec / np.where(ok[..., None], ev, 1.0)[..., None, :]) @ np.swapaxes(vec, -1, -2)
    var = np.linalg.eigvalsh(inv @ W @ inv)[..., -1]
    return np.where(ok, np.sqrt(np.maximum(var, 0.0)), np.inf)


def _head_frame_residuals(sample: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Align every frame (t, M, 3) to a mean shape by weighted OPA, point weights (M,) (generalised
    Procrustes from the most complete frame, three passes) -> (per-point RMS motion in that head frame (M,),
    +inf for points seen in fewer than 3 frames; the mean shape (M, 3))."""
    mean = sample[int(np.argmax(np.isfinite(sample).all(-1).sum(-1)))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # points never seen -> NaN mean, inf residual
        for _ in range(3):
            R, _, t = align(sample, mean[None], weights=weights)
            head = apply(R, 1.0, t, sample)
            mean = np.nanmean(head, axis=0)
        d2 = np.sum((head - mean) ** 2, -1)
        r = np.sqrt(np.nanmean(d2, axis=0))
    n = np.isfinite(d2).sum(0)
    return np.where(n >= min(3, len(sample)), r, np.inf), mean


def _best_prefix(order: np.ndarray, mean: np.ndarray, r_mm: np.ndarray, k_min: int, k_max: int) -> int:
    """Size k in [k_min, k_max] of the prefix of `order` (stillest first) with the smallest predicted
    rotation error."""
    n = int(np.isfinite(r_mm[order]).sum())
    sizes = np.arange(min(k_min, n), min(k_max, n) + 1)
    if sizes.size <= 1:
        return int(sizes[0]) if sizes.size else 0
    idx = order[:n]
    mask = np.arange(n)[None, :] < sizes[:, None]  # (sizes, n) prefix masks
    errs = _predicted_error(mean[idx], r_mm[idx], mask)
    return int(sizes[int(np.argmin(errs))])


def _resize(chosen: list[int], pool: np.ndarray, mean: np.ndarray, r_mm: np.ndarray, k: int) -> list[int]:
    """Grow or shrink `chosen` to k points, each step adding (from `pool`) or removing the point that leaves
    the smallest predicted rotation error (so a fixed-size set stays spread, never a clump)."""
    chosen = list(chosen)
    while len(chosen) != k:
        if len(chosen) > k:
            cands = [chosen[:j] + chosen[j + 1:] for j in range(len(chosen))]
        else:
            rest = [int(c) for c in pool if c not in chosen]
            if not rest:
                break
            cands = [chosen + [c] for c in rest]
        idx = np.array(cands)
        errs = _predicted_error(mean[idx], r_mm[idx])
        lever = np.linalg.eigvalsh(_inertia(mean[idx]))[:, 0]  # tie-break (e.g. < 3 points): the widest
        chosen = cands[int(np.lexsort((-lever, errs))[0])]
    return chosen


def choose_stable_points(shapes: np.ndarray, k: int | None = None, iterations: int = 10,
                         max_frames: int = 2000) -> StableSet:
    """Points that are both still and spread over the head, so they fix each frame's rotation well.

    Iterative re-weighted ordinary Procrustes finds the head frame: align every frame on all points, weigh
    each point by 1 / its RMS motion^2 in that frame, repeat until the weights settle. Then rank the points by
    that motion and keep the stillest prefix whose linearised rotation error (residuals propagated through
    the set's rotational inertia) is smallest, re-measuring on the set's own head frame until it settles.
    A fixed k grows/shrinks that set by the same error measure. Uses at most `max_frames` frames.
    """
    shapes = _check_shapes(shapes)
    T, M, _ = shapes.shape
    if M < 3 or T == 0:
        raise InputError(f"choosing stable points needs frames of at least 3 points, got shape {shapes.shape}")
    sample = shapes[np.linspace(0, T - 1, min(T, max_frames)).round().astype(int)]
    seen = np.isfinite(sample).all(-1).sum(0) >= min(3, len(sample))
    if seen.sum() < 3:
        raise InputError(f"fewer than 3 points are reconstructed in enough frames ({int(seen.sum())} of {M})")
    k_min = min(int(seen.sum()), 4)
    w = seen.astype(float)
    for _ in range(iterations):  # re-weighted OPA: each point weighs 1 / its head-frame motion variance
        r, mean = _head_frame_residuals(sample, w)
        w_new = np.where(np.isfinite(r), 1.0 / (r * r + NOISE_FLOOR_MM ** 2), 0.0)
        if np.allclose(w_new, w, rtol=0.02):
            break
        w = w_new
    subset = np.nonzero(seen)[0]
    for _ in range(iterations):  # then the best still, spread prefix, measured on its own head frame
        order = np.argsort(r, kind="stable")
        new = np.sort(order[:_best_prefix(order, mean, r, k_min, M)])
        if np.array_equal(new, subset):
            break
        subset = new
        r, mean = _head_frame_residuals(sample, np.isin(np.arange(M), subset).astype(float))
    chosen = [int(i) for i in subset]
    if k is not None and len(chosen) != k:
        pool = order[: int(np.isfinite(r).sum())]
        chosen = _resize(chosen, pool, mean, r, int(min(max(k, 3), pool.size)))
    r, mean = _head_frame_residuals(sample, np.isin(np.arange(M), chosen).astype(float))
    return _describe(chosen, r, mean)


def _describe(chosen: list[int], r_mm: np.ndarray, mean: np.ndarray) -> StableSet:
    """The StableSet record of `chosen` given the head-frame residuals and mean shape."""
    ok = np.isfinite(mean).all(-1)
    cond, lever = rotation_conditioning(mean[chosen])
    _, lever_all = rotation_conditioning(mean[ok])
    idx = np.array(chosen)
    pred = float(np.rad2deg(_predicted_error(mean[idx], r_mm[idx])))
    return StableSet(sorted(chosen), r_mm, float(np.sqrt(np.mean(r_mm[idx] ** 2))), cond,
                     lever / lever_all if lever_all > 0 else 0.0, pred)


def suggest_stable_points(shapes: np.ndarray, k: int | None = None) -> tuple[list[int], np.ndarray]:
    """(chosen indices, per-point head-frame motion in mm) of choose_stable_points (k=None: automatic size)."""
    s = choose_stable_points(shapes, k)
    return s.indices, s.residual_mm


def separate(shapes: np.ndarray, reference: np.ndarray, stable: list[int] | np.ndarray) -> HeadPose:
    """Rigid/non-rigid separation of shapes (T, M, 3) against `reference` (M, 3) on the `stable` points.

    Frames where fewer than 3 stable points were reconstructed get NaN pose and deformation (counted in
    counts["no_pose"]); nothing is filled in silently.
    """
    shapes = _check_shapes(shapes)
    reference = np.asarray(reference, float)
    T, M, _ = shapes.shape
    if reference.shape != (M, 3):
        raise InputError(f"reference has shape {reference.shape}, shapes have {M} points")
    stable = np.asarray(stable, int).ravel()
    if stable.size < 3 or stable.min() < 0 or stable.max() >= M or len(set(stable.tolist())) != stable.size:
        raise InputError(f"stable points {stable.tolist()} must be at least 3 distinct indices in 0..{M - 1}")
    if np.isnan(reference[stable]).any():
        raise InputError("the reference misses some of the stable points")
    src = reference[stable]
    dst = shapes[:, stable]
    nvalid = (~np.isnan(dst).any(-1)).sum(-1)
    R, _, t = align(src[None], dst)
    valid = (nvalid >= 3) & np.isfinite(R).all(axis=(1, 2))
    R[~valid] = np.nan
    t[~valid] = np.nan
    deformation = (shapes - t[:, None, :]) @ R  # rows: R^T (x - t)
    fitted = src @ np.swapaxes(R, -1, -2) + t[:, None, :]
    sq = np.sum((fitted - dst) ** 2, -1)
    ok = np.isfinite(sq)
    resid = np.sqrt(np.where(ok, sq, 0.0).sum(-1) / np.maximum(ok.sum(-1), 1))
    resid = np.where(valid, resid, np.nan)
    counts = {"frames": int(T), "posed": int(valid.sum()), "no_pose": int((~valid).sum())}
    return HeadPose(R, matrix_to_euler(R), t, deformation, resid, valid, counts)


def axis_statistics(values: np.ndarray, names: tuple[str, ...] | list[str]) -> dict[str, dict]:
    """{name: {min, max, mean, std}} of each column of values (frames, len(names)) over its finite entries
    (as thesis Tables 6.1/6.2); None for a column without any. The one place pose statistics are computed."""
    v = np.asarray(values, float)
    out = {}
    for i, name in enumerate(names):
        c = v[np.isfinite(v[:, i]), i]
        out[name] = ({"min": float(c.min()), "max": float(c.max()), "mean": float(c.mean()),
                      "std": float(c.std())} if c.size else {"min": None, "max": None, "mean": None, "std": None})
    return out


def pose_statistics(angles_deg: np.ndarray, translation_mm: np.ndarray | None = None) -> dict[str, dict]:
    """Per-axis min, max, mean, std of nod/yaw/roll (deg) and optionally tx/ty/tz (mm), ignoring frames
    without a pose."""
    cols = [np.asarray(angles_deg, float).reshape(-1, 3)]
    names = ["nod_deg", "yaw_deg", "roll_deg"]
    if translation_mm is not None:
        cols.append(np.asarray(translation_mm, float).reshape(-1, 3))
        names += ["tx_mm", "ty_mm", "tz_mm"]
    return axis_statistics(np.concatenate(cols, axis=1), names)


def mean_frame_neutral_span(shapes: np.ndarray, length: int, stable: list[int] | np.ndarray) -> tuple[int, int]:
    """A neutral span [start, stop) that is still, at rest *and* near the head's mean orientation.

    The pose is relative to the neutral span's orientation, so a span where the head happens to be turned a
    few degrees composes that turn into every frame's Euler angles (a time-varying error of up to tenths of
    a degree per axis, not a constant). From a first separation on the stillest span: per window the head's
    deformation spread (mm, rigid motion removed) plus its mean rotation away from the sequence's mean
    rotation, as the displacement (mm) that rotation gives the shape's RMS radius; the cheapest window wins.
    """
    from geometry.rotations import angle_between_deg, mean_rotation

    shapes = _check_shapes(shapes)
    start, stop = suggest_neutral_span(shapes, length)
    first = separate(shapes, neutral_reference(shapes, start, stop), stable)
    if first.valid.sum() < 2:
        return start, stop
    M = mean_rotation(first.rotation[first.valid])
    dist = np.where(first.valid, np.deg2rad(angle_between_deg(first.rotation, M[None])), np.inf)
    ref = neutral_reference(shapes, start, stop)
    radius_mm = float(np.sqrt(np.nanmean(np.sum(ref ** 2, -1))))
    T = len(dist)
    c = np.concatenate([[0.0], np.cumsum(np.where(np.isfinite(dist), dist, 0.0))])
    bad = np.concatenate([[0], np.cumsum(~np.isfinite(dist))])
    away = (c[length:] - c[:-length]) / length
    away = np.where(bad[length:] - bad[:-length] > 0, np.inf, away)
    cost = window_spread_mm(first.deformation_mm, length) + radius_mm * away
    if T < length or not np.isfinite(cost).any():
        return start, stop
    s = int(np.argmin(cost))
    return s, s + length
