"""The demo's verdict table: per stage one key metric, its unit, the target the project promises
(docs/targets.md) and whether the demo met it; and the de-duplicated, plainly printed scores."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from app.jobs.corpus import UTTERANCE_DEFINITION  # noqa: F401 - one definition, shown by the Corpus panel too


@dataclass(frozen=True)
class Target:
    """One stage's promise: `metric` (a score key of that stage) compared with `bound` ('<=', '>=' or '==')."""

    stage: str
    metric: str
    unit: str
    op: str
    bound: float | bool
    why: str

    def text(self) -> str:
        """The target as printed, e.g. '<= 2 deg'."""
        if isinstance(self.bound, bool):
            return "yes" if self.bound else "no"
        return f"{self.op} {self.bound:g}{(' ' + self.unit) if self.unit else ''}"

    def met(self, value: Any) -> bool | None:
        """Whether a value meets the target (None when the value is missing or not a number)."""
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return None
        if isinstance(self.bound, bool):
            return bool(value) == self.bound
        v = float(value)
        return v <= self.bound if self.op == "<=" else v >= self.bound if self.op == ">=" else v == self.bound


TARGETS: list[Target] = [
    Target("ingest", "video_offset_err_frames_max", "frames", "<=", 0, "timecode sync is frame-exact"),
    Target("calibration", "rms_px_max", "px", "<=", 1.0, "reprojection RMS of every camera under a pixel"),
    Target("tracking", "landmark_err_px_mean", "px", "<=", 3.0, "mean 2D landmark error where the truth is visible"),
    Target("reconstruction", "pose_err_deg_max_axis", "deg", "<=", 2.0, "RMS head-rotation error, worst axis"),
    Target("corpus", "feature_frames_match", "", "==", True, "every feature stream has the pose's frame count"),
    Target("learning", "blstm_learns", "", "==", True, "the speaker BLSTM learns past its first epoch (no overfit "
           "flag)"),
    Target("review", "cca_pooled_margin", "CCA", ">=", 0.0, "pooled CCA ahead of the best null baseline"),
]


def verdict(scores: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per stage that ran: stage, metric, value, unit, target, pass (None: not scored)."""
    rows = []
    for t in TARGETS:
        if t.stage not in scores:
            continue
        value = scores[t.stage].get(t.metric)
        rows.append({"stage": t.stage, "metric": t.metric, "value": value, "unit": t.unit, "target": t.text(),
                     "pass": t.met(value), "why": t.why})
    return rows


def dedupe(scores: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each score key once: a key an earlier stage also reports is kept only in the last stage reporting it
    (the review scores the runs beside the nulls, so its numbers replace the learning step's own)."""
    seen: set[str] = set()
    out: dict[str, dict[str, Any]] = {}
    for stage in reversed(list(scores)):
        out[stage] = {k: v for k, v in scores[stage].items() if k not in seen}
        seen |= set(scores[stage])
    return {stage: out[stage] for stage in scores}


def shown(v: Any) -> str:
    """A score as printed: booleans yes/no, floats to 4 significant digits."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
