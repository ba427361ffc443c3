"""Box merging through OpenCV's NMS equals the greedy merge it replaced."""

from __future__ import annotations

import numpy as np

from tracking.detect import iou, merge_boxes


def _greedy(boxes: np.ndarray, iou_min: float = 0.3) -> np.ndarray:
    """The hand-written greedy merge (largest first, each cluster averaged) that merge_boxes replaced."""
    order = np.argsort(-(boxes[:, 2] * boxes[:, 3]), kind="stable")
    boxes = boxes[order]
    used = np.zeros(len(boxes), bool)
    out = []
    for i in range(len(boxes)):
        if used[i]:
            continue
        ov = (iou(boxes[i], boxes) >= iou_min) & ~used
        used |= ov
        out.append(boxes[ov].mean(0))
    return np.array(out)


def test_nms_merge_equals_greedy_merge():
    rng = np.random.default_rng(0)
    for trial in range(300):
        k = int(rng.integers(1, 12))
        centres = rng.uniform(0, 200, (int(rng.integers(1, 4)), 2))
        c = centres[rng.integers(0, len(centres), k)] + rng.normal(0, 12, (k, 2))
        side = rng.uniform(20, 80, (k, 1)) * [1, rng.uniform(0.9, 1.1)]
        boxes = np.concatenate([c - side / 2, side], 1)
        np.testing.assert_allclose(merge_boxes(boxes), _greedy(boxes), err_msg=f"trial {trial}")
    assert merge_boxes(np.zeros((0, 4))).shape == (0, 4)
