"""The bad-frame queue: rank the frames of a stream most worth a wrangler's look, with the reasons.

Signals (each normalised to "how unusual for this stream"): fit error against the stream's own median
and spread, tracker status (failed / uncertain), sudden jumps of the shape between frames relative to
face size, cross-view reprojection error, and landmarks missing inside a tracked span. Frames already
corrected or annotated by hand, and excluded spans, are left out.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from capture.store import STATUS

HAND = (STATUS["annotated"], STATUS["corrected"])


@dataclass
class QueueItem:
    """One frame worth a look: its score (higher is worse) and why."""

    camera: str
    frame: int
    score: float
    reasons: list[str]


def robust_z(x: np.ndarray) -> np.ndarray:
    """(x - median) / (1.4826 MAD), NaN-safe; 0 where the spread is nil."""
    if not np.isfinite(x).any():
        return np.zeros_like(x)
    med = np.nanmedian(x)
    mad = 1.4826 * np.nanmedian(np.abs(x - med))
    return np.nan_to_num((x - med) / mad if mad > 0 else np.zeros_like(x), nan=0.0)


def jump_px_per_face(landmarks: np.ndarray) -> np.ndarray:
    """Per frame, the mean landmark displacement from the previous frame divided by face size (NaN if unknown)."""
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # untracked frames are all-NaN: that is expected
        size = np.nanmax(np.ptp(landmarks, axis=1), axis=-1) if landmarks.size else np.zeros(0)
        d = np.full(len(landmarks), np.nan)
        if len(landmarks) > 1:
            d[1:] = np.nanmean(np.linalg.norm(np.diff(landmarks, axis=0), axis=-1), axis=-1)
        return d / size


def frame_scores(landmarks: np.ndarray, fit_error: np.ndarray | None, status: np.ndarray,
                 reproj_px: np.ndarray | None = None) -> tuple[np.ndarray, list[list[str]]]:
    """Score (frames,) and reasons per frame for one stream."""
    n = len(status)
    score = np.zeros(n)
    reasons: list[list[str]] = [[] for _ in range(n)]

    def add(mask: np.ndarray, amount: np.ndarray | float, why: str) -> None:
        score[mask] += amount if np.isscalar(amount) else amount[mask]
        for i in np.flatnonzero(mask):
            reasons[i].append(why)

    if fit_error is not None and np.isfinite(fit_error).any():
        z = robust_z(np.asarray(fit_error, float))
        add(z > 3, np.clip(z, 0, 20) / 3, "high fit error")
    add(status == STATUS["failed"], 3.0, "tracking failed")
    add(status == STATUS["uncertain"], 1.5, "uncertain fit")
    jump = jump_px_per_face(landmarks)
    add(np.nan_to_num(jump) > 0.05, np.nan_to_num(jump) * 20, "sudden jump")
    if reproj_px is not None:
        r = np.nan_to_num(np.asarray(reproj_px, float))
        add(r > 3.0, r / 3.0, "disagrees with the other views")
    tracked = np.isin(status, (STATUS["tracked"], STATUS["uncertain"], STATUS["interpolated"]))
    missing = np.isnan(landmarks).any(axis=(1, 2)) & tracked
    add(missing, 1.0, "landmarks missing")
    return score, reasons


def bad_frames(streams: dict[str, dict[str, np.ndarray]], exclusions: np.ndarray | None = None,
               min_score: float = 1.0) -> list[QueueItem]:
    """Ranked queue over several streams: each stream a dict of landmarks, status, fit_error, reproj_px."""
    items = []
    for cam, s in streams.items():
        status = np.asarray(s["status"])
        score, why = frame_scores(np.asarray(s["landmarks"], float), s.get("fit_error"), status, s.get("reproj_px"))
        skip = np.isin(status, HAND)
        if exclusions is not None:
            for a, b in np.asarray(exclusions).reshape(-1, 2):
                skip[a:b] = True
        for f in np.flatnonzero((score >= min_score) & ~skip):
            items.append(QueueItem(cam, int(f), float(score[f]), why[f]))
    items.sort(key=lambda it: (-it.score, it.camera, it.frame))
    return items


@dataclass
class QueueSpan:
    """Consecutive bad frames of one camera, shown as one row: where, how many, and the worst of them."""

    camera: str
    first: int
    last: int
    count: int
    worst: QueueItem


def spans(items: list[QueueItem], max_gap: int = 1) -> list[QueueSpan]:
    """Group queue items into per-camera runs of frames at most `max_gap` apart, worst span first."""
    by_cam: dict[str, list[QueueItem]] = {}
    for it in items:
        by_cam.setdefault(it.camera, []).append(it)
    out: list[QueueSpan] = []
    for cam, its in by_cam.items():
        its.sort(key=lambda it: it.frame)
        run = [its[0]]
        for it in its[1:] + [None]:
            if it is not None and it.frame - run[-1].frame <= max_gap:
                run.append(it)
                continue
            out.append(QueueSpan(cam, run[0].frame, run[-1].frame, len(run), max(run, key=lambda r: r.score)))
            run = [it] if it is not None else []
    out.sort(key=lambda s: -s.worst.score)
    return out
