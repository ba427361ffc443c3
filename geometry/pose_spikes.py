"""Suspicious head-pose frames: rotation jumps far beyond a take's own frame-to-frame motion.

A frame-to-frame step is the geodesic angle (deg) between the rotations of two adjacent posed frames. A step
is suspicious when it exceeds max(MIN_JUMP_DEG, JUMP_FACTOR x the take's median step): the median is robust
to the jumps themselves, the factor keeps a take that moves a lot from flagging its ordinary motion, and the
floor keeps a very still take from flagging a normal nod (a smooth 60 deg/s turn is 2.4 deg a frame at 25 fps
and 1 deg at 59.94 fps, under the floor). Each suspicious step is blamed on one frame:

- a frame that jumps away and comes back (both of its steps suspicious, its neighbours close to each other):
  a spike;
- else the frame beside a gap (a run of frames without pose), whose one step disagrees with the motion on its
  other side: the pose found next to a tracking loss, the classic place for a wrong fit;
- else the frame after the step: a jump.

Flagged frames one frame apart are merged into spans. Plain numpy (and scipy rotations); no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.rotations import angle_between_deg, euler_to_matrix

MIN_JUMP_DEG = 5.0
JUMP_FACTOR = 6.0
AXIS_NAMES = ("nod", "yaw", "roll")


@dataclass(frozen=True)
class PoseFlag:
    """A span of suspicious frames [first, last] with its largest jump (deg, on `axis`) and why."""

    first: int
    last: int
    jump_deg: float
    axis: str
    reason: str

    @property
    def frames(self) -> int:
        """Frames in the span."""
        return self.last - self.first + 1


def rotation_steps_deg(angles_deg: np.ndarray) -> np.ndarray:
    """(T-1,) geodesic angle (deg) between each frame's rotation and the next; NaN where either has no pose."""
    a = np.asarray(angles_deg, float)[:, :3]
    ok = np.isfinite(a).all(axis=1)
    steps = np.full(max(len(a) - 1, 0), np.nan)
    both = ok[:-1] & ok[1:]
    if both.any():
        idx = np.nonzero(both)[0]
        steps[idx] = angle_between_deg(euler_to_matrix(a[idx]), euler_to_matrix(a[idx + 1]))
    return steps


def jump_threshold_deg(steps_deg: np.ndarray, min_jump_deg: float = MIN_JUMP_DEG,
                       factor: float = JUMP_FACTOR) -> float:
    """The step (deg) above which a take's rotation jump is suspicious: max(floor, factor x median step)."""
    s = np.asarray(steps_deg, float)
    s = s[np.isfinite(s)]
    return float(max(min_jump_deg, factor * np.median(s))) if s.size else float(min_jump_deg)


def _gap_beside(ok: np.ndarray, frame: int, side: int) -> int:
    """Length of the run of frames without pose right beside `frame` on `side` (-1 before, +1 after)."""
    n, i = 0, frame + side
    while 0 <= i < len(ok) and not ok[i]:
        n, i = n + 1, i + side
    return n


def _dominant(a: np.ndarray, i: int, j: int) -> tuple[str, float]:
    """(axis name, |change| deg) of the Euler angle that changes most between frames i and j."""
    d = np.abs(a[j, :3] - a[i, :3])
    k = int(np.argmax(d))
    return AXIS_NAMES[k], float(d[k])


def pose_spikes(angles_deg: np.ndarray, min_jump_deg: float = MIN_JUMP_DEG,
                factor: float = JUMP_FACTOR) -> list[PoseFlag]:
    """Suspicious frames of a pose track (T x 3+ nod, yaw, roll deg; NaN rows: no pose), merged into spans,
    each with the reason, e.g. "nod jumps 20.3° beside a 12-frame gap" (see the module doc for the rule)."""
    a = np.asarray(angles_deg, float)
    if a.ndim != 2 or a.shape[1] < 3 or len(a) < 2:
        return []
    ok = np.isfinite(a[:, :3]).all(axis=1)
    steps = rotation_steps_deg(a)
    thr = jump_threshold_deg(steps, min_jump_deg, factor)
    big = np.nan_to_num(steps, nan=0.0) > thr
    typical = float(np.nanmedian(steps)) if np.isfinite(steps).any() else 0.0
    blamed: dict[int, tuple[str, float, str]] = {}   # frame -> (axis, jump deg, reason)
    for t in np.nonzero(big)[0]:
        a_i, b_i = int(t), int(t) + 1
        if a_i in blamed or b_i in blamed:
            continue                                    # the other step of a spike already blamed
        if b_i + 1 < len(a) and big[b_i] and ok[b_i + 1]:
            back = float(angle_between_deg(euler_to_matrix(a[a_i, :3]), euler_to_matrix(a[b_i + 1, :3])))
            if back < 0.5 * min(steps[a_i], steps[b_i]):
                axis, d = _dominant(a, a_i, b_i)
                blamed[b_i] = (axis, d, f"{axis} spikes {d:.1f}° for one frame and back")
                continue
        gap_before, gap_after = _gap_beside(ok, a_i, -1), _gap_beside(ok, b_i, +1)
        calm_after = b_i + 1 >= len(a) or not big[b_i]
        calm_before = a_i == 0 or not big[a_i - 1]
        if gap_before and a_i > 0 and calm_after:
            frame, gap = a_i, gap_before
        elif gap_after and b_i < len(a) - 1 and calm_before:
            frame, gap = b_i, gap_after
        else:
            frame, gap = b_i, 0
        axis, d = _dominant(a, a_i, b_i)
        where = f" beside a {gap}-frame gap" if gap else f" (typical step {typical:.1f}°)"
        blamed[frame] = (axis, d, f"{axis} jumps {d:.1f}°{where}")
    return _merge(blamed)


def _merge(blamed: dict[int, tuple[str, float, str]]) -> list[PoseFlag]:
    """Flagged frames one frame apart as one span, named by its largest jump."""
    out: list[PoseFlag] = []
    for f in sorted(blamed):
        axis, d, why = blamed[f]
        if out and f - out[-1].last <= 2:
            prev = out[-1]
            keep = (prev.axis, prev.jump_deg, prev.reason) if prev.jump_deg >= d else (axis, d, why)
            out[-1] = PoseFlag(prev.first, f, keep[1], keep[0], keep[2])
        else:
            out.append(PoseFlag(f, f, d, axis, why))
    return out
