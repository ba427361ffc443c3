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
from geometry.procrustes import align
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


def relative_motion_mm(shapes: np.ndarray, max_frames: int = 2000) -> np.ndarray:
    """(M, M) std over time (mm) of every inter-point distance: small = the two points move rigidly together.

    Uses at most `max_frames` evenly spaced frames; pairs never seen together are +inf.
    """
    shapes = _check_shapes(shapes)
    T = shapes.shape[0]
    idx = np.linspace(0, T - 1, min(T, max_frames)).round().astype(int) if T else np.zeros(0, int)
    s = shapes[idx]
    d = np.linalg.norm(s[:, :, None, :] - s[:, None, :, :], axis=-1)  # (t, M, M)
    n = np.isfinite(d).sum(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # pairs never seen together -> inf below
        sd = np.nanstd(d, axis=0) if d.size else np.zeros(d.shape[1:])
    return np.where(n >= 2, sd, np.inf)


def suggest_stable_points(shapes: np.ndarray, k: int = 4) -> tuple[list[int], np.ndarray]:
    """Suggest k mutually rigid points and rank all points by how little they move relative to the others.

    Returns (chosen indices, ranking score per point (M,) in mm: median relative-distance std). The chosen
    set is grown greedily from the most rigid pair, each time adding the point whose worst relative motion to
    the set is smallest, skipping points that would leave the set (near-)collinear.
    """
    shapes = _check_shapes(shapes)
    M = shapes.shape[1]
    if M < 3:
        raise InputError(f"pose needs at least 3 points per shape, got {M}")
    k = int(min(max(k, 3), M))
    sd = relative_motion_mm(shapes)
    off = sd + np.diag(np.full(M, np.inf))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # points never seen give all-NaN rows -> inf below
        score = np.nanmedian(np.where(np.isfinite(off), off, np.nan), axis=1)
    score = np.where(np.isfinite(score), score, np.inf)
    i, j = np.unravel_index(np.argmin(off), off.shape)
    chosen = [int(i), int(j)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(shapes, axis=0)
    spread = np.linalg.norm(mean[chosen[0]] - mean[chosen[1]])
    while len(chosen) < k:
        nxt = _next_stable(off, chosen, mean, 0.05 * spread)
        if nxt is None:
            break
        chosen.append(nxt)
    return chosen, score


def _next_stable(off: np.ndarray, chosen: list[int], mean: np.ndarray, tol_mm: float) -> int | None:
    """The point with the smallest worst relative motion to `chosen` that keeps the set non-collinear."""
    worst = off[:, chosen].max(1)
    worst[chosen] = np.inf
    for c in np.argsort(worst):
        if not np.isfinite(worst[c]):
            return None
        if len(chosen) == 2 and _collinear(mean[chosen + [int(c)]], tol_mm):
            continue
        return int(c)
    return None


def _collinear(p: np.ndarray, tol_mm: float) -> bool:
    """Whether 3 points (3, 3) lie within tol_mm of the line through the first two."""
    a, b, c = p
    u = b - a
    n = np.linalg.norm(u)
    if not np.isfinite(n) or n == 0:
        return True
    return bool(np.linalg.norm(np.cross(u / n, c - a)) < tol_mm)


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


def pose_statistics(angles_deg: np.ndarray, translation_mm: np.ndarray | None = None) -> dict[str, dict]:
    """Per-axis min, max, mean, std (as thesis Tables 6.1/6.2), ignoring frames without a pose."""
    axes = {"nod_deg": 0, "yaw_deg": 1, "roll_deg": 2}
    cols = [np.asarray(angles_deg, float)[:, i] for i in range(3)]
    if translation_mm is not None:
        axes.update({"tx_mm": 3, "ty_mm": 4, "tz_mm": 5})
        cols += [np.asarray(translation_mm, float)[:, i] for i in range(3)]
    out = {}
    for name, i in axes.items():
        v = cols[i][np.isfinite(cols[i])]
        out[name] = ({"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean()),
                      "std": float(v.std())} if v.size else
                     {"min": None, "max": None, "mean": None, "std": None})
    return out
