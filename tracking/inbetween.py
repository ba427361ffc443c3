"""Keyframe in-betweening: fill a span between two corrected frames by re-fitting from both ends.

Linear interpolation of the two key shapes seeds each frame; where a fitter is given, the span is fitted
forward from the first key and backward from the second, and the two tracks are blended with weights
that fall linearly with distance from their key. Points can be switched to plain interpolation.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

FitFn = Callable[[int, np.ndarray], tuple[np.ndarray, float]]  # (frame, init shape) -> (shape, error)


def linear(key_a: np.ndarray, key_b: np.ndarray, n_between: int) -> np.ndarray:
    """Shapes (n_between, P, 2) linearly between two key shapes (exclusive of the keys)."""
    w = (np.arange(1, n_between + 1) / (n_between + 1))[:, None, None]
    return (1 - w) * key_a[None] + w * key_b[None]


def inbetween(frame_a: int, key_a: np.ndarray, frame_b: int, key_b: np.ndarray, fit: FitFn | None = None,
              linear_points: np.ndarray | None = None) -> np.ndarray:
    """Shapes for frames frame_a+1 .. frame_b-1; `linear_points` (bool per point) stay interpolated."""
    n = frame_b - frame_a - 1
    if n <= 0:
        return np.zeros((0,) + key_a.shape)
    lin = linear(key_a, key_b, n)
    if fit is None:
        return lin
    fwd, bwd = np.empty_like(lin), np.empty_like(lin)
    prev = key_a
    for i in range(n):
        prev, _ = fit(frame_a + 1 + i, prev + (lin[i] - (lin[i - 1] if i else key_a)))
        fwd[i] = prev
    prev = key_b
    for i in range(n - 1, -1, -1):
        prev, _ = fit(frame_a + 1 + i, prev + (lin[i] - (lin[i + 1] if i < n - 1 else key_b)))
        bwd[i] = prev
    w = (np.arange(1, n + 1) / (n + 1))[:, None, None]
    out = (1 - w) * fwd + w * bwd
    if linear_points is not None:
        out[:, np.asarray(linear_points, bool)] = lin[:, np.asarray(linear_points, bool)]
    return out
