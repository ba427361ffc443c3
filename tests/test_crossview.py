"""Cross-view recovery on the tiny demo: frames knocked out of one view come back from the other two, accurately."""

from __future__ import annotations

import numpy as np

from app.jobs.base import JobContext
from app.jobs.track import cross_view_pass
from capture import groundtruth
from capture.calibration_store import save_cameras
from capture.store import STATUS


def test_lost_frames_recovered_from_the_other_views(tracked_tiny_demo):
    project = tracked_tiny_demo
    gt = groundtruth.load(project.root)
    take = sorted(project.config.takes)[0]
    with project.store.transaction() as f:
        save_cameras(f, {c: gt.cameras[c] for c in ("A_left", "A_centre", "A_right")},
                     provenance={"source": "ground truth (test)"})
        g = f"takes/{take}/A_left"
        st = f[f"{g}/status"][()]
        good = np.flatnonzero(st == STATUS["tracked"])
        knocked = good[(good > 40) & (good < 140)][:30]
        st[knocked] = STATUS["no_face"]
        lm = f[f"{g}/landmarks"][()]
        lm[knocked] = np.nan
        f[f"{g}/status"][...] = st
        f[f"{g}/landmarks"][...] = lm
    assert len(knocked) >= 20
    out = cross_view_pass(JobContext(), project)
    assert out["recovered"] >= 0.8 * len(knocked)
    st = project.store.array(f"takes/{take}/A_left/status")
    lm = project.store.array(f"takes/{take}/A_left/landmarks")
    back = knocked[st[knocked] == STATUS["tracked"]]
    vis = gt.visible[take]["A_left"][back]
    err = np.linalg.norm(lm[back] - gt.landmarks2d[take]["A_left"][back], axis=-1)[vis]
    assert err.mean() < 1.0, err.mean()


def test_occluded_frames_stay_flagged(tracked_tiny_demo):
    project = tracked_tiny_demo
    gt = groundtruth.load(project.root)
    take = sorted(project.config.takes)[0]
    with project.store.transaction() as f:
        save_cameras(f, {c: gt.cameras[c] for c in ("A_left", "A_centre", "A_right")})
    occluded = np.flatnonzero(gt.occluded[take]["A_centre"] & (gt.visible[take]["A_centre"].mean(1) < 0.6))
    cross_view_pass(JobContext(), project)
    st = project.store.array(f"takes/{take}/A_centre/status")
    assert len(occluded) and not (st[occluded] == STATUS["tracked"]).any()


def test_no_calibration_skips(tracked_tiny_demo):
    assert cross_view_pass(JobContext(), tracked_tiny_demo) == {"skipped": "no calibration"}
