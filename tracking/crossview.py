"""Cross-view recovery: re-initialise a lost view from the other calibrated views of the same subject.

Where a camera lost the face (no face found, or a failed fit) but at least two other cameras of the subject
track it, the landmarks are triangulated from those views and projected into the lost one; the camera's
AAM is fitted from there, and the frame counts as tracked only when that fit passes the same quality test
as any other (fit error against the stream's own good fits, shape plausibility). A hand in front of the face
still fails the test, so occlusions stay flagged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.store import STATUS
from geometry.camera import Camera
from geometry.triangulate import triangulate
from tracking.aam.fit import Fitter
from tracking.aam.model import AAM
from tracking.quality import Thresholds, decide

GOOD = (STATUS["tracked"], STATUS["annotated"], STATUS["corrected"])
LOST = (STATUS["no_face"], STATUS["failed"])


@dataclass
class Recovery:
    """Per camera, how many lost frames were tried and recovered."""

    tried: dict[str, int]
    recovered: dict[str, int]


def recover_lost_views(cameras: dict[str, Camera], streams: dict[str, dict[str, np.ndarray]],
                       models: dict[str, AAM], frames: dict, thresholds: Thresholds | None = None) -> Recovery:
    """Update `streams` (camera -> landmarks, status, fit_error, point_source arrays) in place; see module doc."""
    th = thresholds or Thresholds()
    names = [c for c in streams if c in cameras and c in models and c in frames]
    good_uv = {c: np.where(np.isin(streams[c]["status"], GOOD)[:, None, None], streams[c]["landmarks"], np.nan)
               for c in names}
    tried, recovered = {}, {}
    for c in names:
        others = [o for o in names if o != c]
        s = streams[c]
        lost = np.flatnonzero(np.isin(s["status"], LOST))
        tried[c] = recovered[c] = 0
        if len(others) < 2 or lost.size == 0:
            continue
        uv = np.stack([good_uv[o][lost] for o in others])
        X = triangulate([cameras[o] for o in others], uv, refine_iterations=0).points_mm  # (L, P, 3)
        usable = np.isfinite(X).all(axis=(1, 2))
        ok = np.isin(s["status"], (STATUS["tracked"],)) & np.isfinite(s["fit_error"])
        reference = float(np.median(s["fit_error"][ok])) if ok.sum() >= th.reference_min_frames else None
        fitter = Fitter(models[c])
        k = max(len(models[c].shape_var), 1)
        for f, Xf in zip(lost[usable], X[usable]):
            init = cameras[c].project(Xf)
            tried[c] += 1
            r = fitter.fit(frames[c].frame(int(f)), init)
            code, _ = decide(r.error, reference, r.mahalanobis / np.sqrt(k), 0.0, None, th)
            if code == STATUS["tracked"]:
                s["landmarks"][f] = r.shape
                s["fit_error"][f] = r.error
                s["status"][f] = code
                s["point_source"][f] = code
                recovered[c] += 1
    return Recovery(tried, recovered)
