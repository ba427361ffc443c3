"""Cross-view recovery on the tiny demo: frames knocked out of one view come back from the other two, accurately,
through the production path (`headpose track --json` on a calibrated multi-view project reports them per
stream); occlusions stay flagged; the pass is skipped without a calibration or when turned off."""

from __future__ import annotations

import json

import numpy as np

from app.jobs.base import JobContext
from app.jobs.track import cross_view_pass
from capture import groundtruth
from capture.calibration_store import save_cameras
from capture.store import STATUS


def _calibrate_from_truth(project, gt) -> None:
    """Subject A's cameras calibrated (the truth's, so only recovery is under test)."""
    with project.store.transaction() as f:
        save_cameras(f, {c: gt.cameras[c] for c in ("A_left", "A_centre", "A_right")},
                     provenance={"source": "ground truth (test)"})


def _knock_out(project, take: str, camera: str) -> np.ndarray:
    """Mark 30 well-tracked frames of a stream lost (no face, landmarks NaN); their indices."""
    with project.store.transaction() as f:
        g = f"takes/{take}/{camera}"
        st = f[f"{g}/status"][()]
        good = np.flatnonzero(st == STATUS["tracked"])
        knocked = good[(good > 40) & (good < 140)][:30]
        st[knocked] = STATUS["no_face"]
        lm = f[f"{g}/landmarks"][()]
        lm[knocked] = np.nan
        f[f"{g}/status"][...] = st
        f[f"{g}/landmarks"][...] = lm
    return knocked


def _track_a_right(project, capsys, *flags: str):
    """Calibrate A from the truth, knock frames out of A_left, then `headpose track --json` a sliver of A_right
    only (A_left is left as it is); (truth, take, knocked frames, the JSON's cross_view)."""
    from app.cli import main

    gt = groundtruth.load(project.root)
    take = sorted(project.config.takes)[0]
    _calibrate_from_truth(project, gt)
    knocked = _knock_out(project, take, "A_left")
    project.config.stages["track"] = {"stop": 10}
    project.save_config()
    capsys.readouterr()
    assert main(["track", str(project.root), "--take", take, "--camera", "A_right", *flags, "--json"]) == 0
    return gt, take, knocked, json.loads(capsys.readouterr().out)["cross_view"]


def test_headpose_track_recovers_lost_frames_from_the_other_views(tracked_tiny_demo, capsys):
    project = tracked_tiny_demo
    gt, take, knocked, cv = _track_a_right(project, capsys)
    assert len(knocked) >= 20
    left = next(s for s in cv["streams"] if s["camera"] == "A_left")
    back = np.array([f for a, b in left["recovered_frames"] for f in range(a, b)])
    assert left["recovered"] == len(back) >= 0.8 * len(knocked) and left["tried"] >= left["recovered"]
    assert set(back) <= set(knocked)  # only lost frames are touched
    st = project.store.array(f"takes/{take}/A_left/status")
    lm = project.store.array(f"takes/{take}/A_left/landmarks")
    assert (st[back] == STATUS["tracked"]).all()
    vis = gt.visible[take]["A_left"][back]
    err = np.linalg.norm(lm[back] - gt.landmarks2d[take]["A_left"][back], axis=-1)[vis]
    assert err.mean() < 1.0, err.mean()
    assert cv["recovered"] == sum(s["recovered"] for s in cv["streams"])


def test_the_pass_can_be_turned_off(tracked_tiny_demo, capsys):
    project = tracked_tiny_demo
    _, take, knocked, cv = _track_a_right(project, capsys, "--no-cross-view")
    assert "turned off" in cv["skipped"]
    assert (project.store.array(f"takes/{take}/A_left/status")[knocked] == STATUS["no_face"]).all()


def test_occluded_frames_stay_flagged(tracked_tiny_demo):
    project = tracked_tiny_demo
    gt = groundtruth.load(project.root)
    take = sorted(project.config.takes)[0]
    _calibrate_from_truth(project, gt)
    occluded = np.flatnonzero(gt.occluded[take]["A_centre"] & (gt.visible[take]["A_centre"].mean(1) < 0.6))
    cross_view_pass(JobContext(), project)
    st = project.store.array(f"takes/{take}/A_centre/status")
    assert len(occluded) and not (st[occluded] == STATUS["tracked"]).any()


def test_no_calibration_skips(tracked_tiny_demo):
    assert cross_view_pass(JobContext(), tracked_tiny_demo) == {"skipped": "no calibration"}
