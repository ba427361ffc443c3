"""The demo's stand-in for a wrangler choosing which frames to hand-label: pose extremes and mouth shapes
(used by the demo's tracking step, the tests' tracked fixtures and bench/aam.py; production never calls it)."""

from __future__ import annotations

import numpy as np


def choose_training_frames(pose: np.ndarray, usable: np.ndarray, n: int = 8,
                           shapes: np.ndarray | None = None, n_mouth: int = 0,
                           mouth: tuple[int, int, int, int] | None = None) -> list[int]:
    """Frames at the extremes of nod, yaw and roll (and near neutral), plus, given shapes with a mouth
    (markup.mouth_points: corners, inner top and bottom; None: iBUG 68's for 68 points), the `n_mouth` widest-open
    mouths (speech shapes a pose-only set misses) and half as many closed ones (so the model spans the mouth
    from shut to open, whatever the pose extremes happen to show), among usable frames."""
    idx = np.flatnonzero(usable)
    if len(idx) == 0:
        return []
    chosen: list[int] = []
    if mouth is None and shapes is not None and shapes.shape[1] == 68:
        mouth = (48, 54, 62, 66)
    has_mouths = shapes is not None and n_mouth > 0 and mouth is not None and shapes.shape[1] > max(mouth)
    n_closed = n_mouth // 2 if has_mouths else 0
    if has_mouths:
        left, right, top, bottom = mouth
        gap = np.linalg.norm(shapes[idx, bottom] - shapes[idx, top], axis=-1) / np.maximum(
            np.linalg.norm(shapes[idx, right] - shapes[idx, left], axis=-1), 1e-6)
        for order, count in ((np.argsort(-gap), n_mouth), (np.argsort(gap), n_closed)):
            picked = 0
            for f in idx[order]:
                if picked >= count:
                    break
                if all(abs(int(f) - c) > 10 for c in chosen):
                    chosen.append(int(f))
                    picked += 1
    for axis in range(3):
        for fn in (np.argmin, np.argmax):
            f = int(idx[fn(pose[idx, axis])])
            if f not in chosen:
                chosen.append(f)
    dist = np.linalg.norm(pose[idx, :3] - np.median(pose[idx, :3], 0), axis=1)
    total = n + n_mouth + n_closed
    for f in idx[np.argsort(dist)]:
        if len(chosen) >= total:
            break
        if all(abs(int(f) - c) > 5 for c in chosen):
            chosen.append(int(f))
    return sorted(chosen[:total])
