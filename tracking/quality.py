"""Per-frame quality of a fit and the status it earns: tracked, uncertain or failed.

Four cues, each relative so they carry across cameras and people: the fit error against the stream's own
running median of accepted fits (`ErrorReference`), the Mahalanobis distance of the non-rigid shape
parameters per mode (plausibility), the landmark jump since the previous frame as a fraction of the face size,
and, where the detector ran, the overlap of its box with the landmarks' box. A fit with landmarks beyond the
picture's edge is at most uncertain (`beyond_picture`): those points are the model's guess, not a measurement.

Doubt is cheap and failure is expensive: an uncertain frame keeps its landmarks (and is queued for review),
a failed one loses them and tracking stops until the face is found again. So the uncertain test is
sensitive (1.6x the reference, with a low floor) and the failed test specific (3x the reference with a
floor that keeps near-perfect synthetic fits from making every unmodelled mouth shape a failure, or an
absolute error no face fit reaches).
"""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from capture.rates import THESIS_FPS
from capture.store import STATUS

MAX_UNCERTAIN_RUN_S = 2.0  # consecutive uncertain time before a run counts as lost (frames: the rig's rate)


@dataclass
class Thresholds:
    """Limits for the status decision (ratios of the reference error, per-mode Mahalanobis, face fractions)."""

    error_uncertain: float = 1.6
    error_failed: float = 3.0
    error_floor: float = 0.05  # for the uncertain test, reference errors below this count as this
    error_floor_failed: float = 0.15  # for the failed test: a near-perfect reference must not make a fit "fail"
    error_abs_uncertain: float = 0.25  # absolute limits (a flat or non-face patch scores ~1), always applied
    error_abs_failed: float = 0.6
    reference_min_frames: int = 5  # the running reference is used once this many frames were accepted
    maha_uncertain: float = 3.0
    maha_failed: float = 5.0
    jump_uncertain: float = 0.08
    jump_failed: float = 0.25
    detector_iou_min: float = 0.3
    max_uncertain_run: int = round(MAX_UNCERTAIN_RUN_S * THESIS_FPS)  # in frames; track_options: the rig's rate

    def to_dict(self) -> dict:
        """Plain dict (stored as provenance)."""
        return asdict(self)


class ErrorReference:
    """Running median of the fit errors of accepted frames (the stream's own notion of a good fit)."""

    def __init__(self, initial: float | None = None, window: int = 60) -> None:
        self.values: deque[float] = deque(maxlen=window)
        self.initial = initial

    def add(self, error: float) -> None:
        """Record the error of an accepted frame."""
        self.values.append(float(error))

    def value(self, floor: float, min_frames: int = 1) -> float | None:
        """The current reference error (median of recent accepted fits), None until min_frames were seen."""
        if len(self.values) >= min_frames:
            return max(statistics.median(self.values), floor)  # <= 60 floats: cheaper than np.median
        return None if self.initial is None else max(self.initial, floor)


def face_size(shape: np.ndarray) -> float:
    """Face size in px: the square root of the landmarks' bounding-box area."""
    span = np.ptp(shape, 0) if np.isfinite(shape).all() else np.nanmax(shape, 0) - np.nanmin(shape, 0)
    return float(np.sqrt(max(span[0] * span[1], 1e-9)))


def jump_fraction(shape: np.ndarray, previous: np.ndarray | None) -> float:
    """Mean landmark displacement since the previous frame as a fraction of the face size (0 if none)."""
    if previous is None:
        return 0.0
    d = shape - previous
    return float(np.hypot(d[:, 0], d[:, 1]).sum() / len(d) / face_size(previous))


def decide(error: float, reference: float | None, maha_per_mode: float, jump: float, det_iou: float | None,
           th: Thresholds) -> tuple[int, float]:
    """Status code and a badness score (>= 1 means failed-level) from the four cues."""
    # fit error against the stream's reference (two floors: sensitive for uncertain, specific for failed),
    # and against the absolute limits that hold whatever the reference
    err_uncertain = error > th.error_abs_uncertain
    err_failed_level = error / th.error_abs_failed
    if reference is not None:
        err_uncertain |= error > th.error_uncertain * max(reference, th.error_floor)
        err_failed_level = max(err_failed_level, error / (th.error_failed * max(reference, th.error_floor_failed)))
    scores = [
        err_failed_level,
        maha_per_mode / th.maha_failed,
        jump / th.jump_failed,
    ]
    failed = err_failed_level > 1.0 or maha_per_mode > th.maha_failed or jump > th.jump_failed
    uncertain = (err_uncertain or maha_per_mode > th.maha_uncertain or jump > th.jump_uncertain
                 or (det_iou is not None and det_iou < th.detector_iou_min))
    badness = float(max(scores))
    if failed:
        return STATUS["failed"], badness
    if uncertain:
        return STATUS["uncertain"], badness
    return STATUS["tracked"], badness


def beyond_picture(shape: np.ndarray, frame_hw: tuple[int, int] | None) -> bool:
    """Whether any landmark (x, y px) lies outside the picture [0, w-1] x [0, h-1] (False without a size)."""
    if frame_hw is None:
        return False
    h, w = frame_hw
    x, y = shape[:, 0], shape[:, 1]
    return bool(((x < 0) | (x > w - 1) | (y < 0) | (y > h - 1)).any())


def is_ok(code: int) -> bool:
    """Whether a status keeps its landmarks as a usable track."""
    return code in (STATUS["tracked"], STATUS["uncertain"], STATUS["annotated"], STATUS["corrected"])
