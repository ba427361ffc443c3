"""The per-frame status decision: sensitive to doubt, specific about failure."""

from __future__ import annotations

import numpy as np

from capture.store import STATUS
from tracking.quality import Thresholds, decide

TH = Thresholds()


def _code(error: float, reference: float | None, maha: float = 0.5, jump: float = 0.01) -> int:
    return decide(error, reference, maha, jump, None, TH)[0]


def test_near_perfect_reference_makes_a_fair_fit_uncertain_not_failed():
    # demo renders fit to ~0.05; a mouth shape the model has not seen doubles or triples that
    assert _code(0.05, 0.05) == STATUS["tracked"]
    assert _code(0.2, 0.05) == STATUS["uncertain"]
    assert _code(0.4, 0.05) == STATUS["uncertain"]


def test_occlusion_level_errors_fail_whatever_the_reference():
    assert _code(0.6, 0.05) == STATUS["failed"]
    assert _code(0.7, 0.3) == STATUS["failed"]  # absolute limit
    assert _code(0.95, None) == STATUS["failed"]


def test_failure_scales_with_a_poor_reference():
    # footage whose good fits score 0.2: 0.5 is still a plausible fit, 0.65 is not
    assert _code(0.5, 0.2) != STATUS["failed"]
    assert _code(0.65, 0.2) == STATUS["failed"]


def test_shape_and_jump_cues():
    assert _code(0.05, 0.05, maha=4.0) == STATUS["uncertain"]
    assert _code(0.05, 0.05, maha=6.0) == STATUS["failed"]
    assert _code(0.05, 0.05, jump=0.3) == STATUS["failed"]


def test_badness_reaches_one_at_failure():
    assert decide(0.61, 0.05, 0.5, 0.01, None, TH)[1] > 1.0
    assert decide(0.1, 0.05, 0.5, 0.01, None, TH)[1] < 1.0


def test_landmarks_beyond_the_picture_are_flagged():
    from tracking.quality import beyond_picture

    shape = np.array([[10.0, 10.0], [630.0, 350.0]])
    assert not beyond_picture(shape, (360, 640))
    assert beyond_picture(shape + [10.0, 0.0], (360, 640))      # x = 640 > w - 1
    assert beyond_picture(shape - [0.0, 10.5], (360, 640))      # y < 0
    assert not beyond_picture(shape + 100, None)                 # no picture size: nothing to judge


def test_queue_spans_group_consecutive_frames_per_camera():
    from tracking.review_queue import QueueItem, spans

    items = [QueueItem("A", f, s, [r]) for f, s, r in ((10, 2.0, "jump"), (11, 5.0, "fit error"), (12, 1.0, "jump"),
                                                       (40, 3.0, "no face"))]
    items.append(QueueItem("B", 11, 9.0, ["reprojection"]))
    got = [(s.camera, s.first, s.last, s.count, s.worst.reasons[0]) for s in spans(items)]
    assert got == [("B", 11, 11, 1, "reprojection"), ("A", 10, 12, 3, "fit error"), ("A", 40, 40, 1, "no face")]
