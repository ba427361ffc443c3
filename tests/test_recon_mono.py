"""The reconstruction stage's monocular paths against the truth: a one-camera project gets pose marked
monocular (calibrated camera, or a focal length guessed from the video size), and on a three-camera subject
the frames only one view sees get a monocular pose, flagged per frame, instead of a gap (a setting turns it
off). Faces: demo-style 68-point heads with realistic motion (tests/mono_faces.py)."""

from __future__ import annotations

import mono_faces as mf
import numpy as np
import pytest
from test_recon_fixtures import rig

from app.jobs.base import JobContext
from capture.calibration_store import save_cameras
from capture.project import MediaRef, Project, Take
from capture.rig import CameraSpec, Rig, Subject, dyadic_rig
from capture.store import write_array
from capture.synthetic.face import make_face

FRAMES = 150


def run(project, ctx, **overrides):
    """The reconstruct stage with these settings over the project's; its Result as JSON."""
    from app.jobs import reconstruct

    return reconstruct.run(ctx, project, reconstruct.Settings.for_project(project, **overrides)).to_json()
FPS = 59.94


def _head(seed: int):
    """(head-frame shapes (T, 68, 3), rotation (T, 3) deg, translation (T, 3) mm) of a demo-style face."""
    face = make_face("A", np.random.default_rng(seed))
    return mf.clip(face.reference, face.basis[:, :68], seed + 7, FRAMES, FPS)


def _world(shapes, rot, trans):
    """World shapes: the head at the origin facing the centre camera (world = seat frame)."""
    from geometry.rotations import euler_to_matrix

    return shapes @ np.swapaxes(euler_to_matrix(rot), -1, -2) + trans[:, None, :]


def _noisy(cam, world, seed: int, noise_px: float = 0.5):
    return cam.project(world) + np.random.default_rng(seed).normal(0, noise_px, world.shape[:2] + (2,))


def _one_camera_project(root, calibrated: bool):
    cam = rig()[1]
    cam.name = "A_centre"
    r = Rig(subjects=[Subject("A", ["A_centre"])], cameras=[CameraSpec("A_centre", "A")])
    p = Project.create(root, r)
    p.add_take(Take("T1", cameras={"A_centre": MediaRef("none.mp4", info={"width": 1920, "height": 1080})},
                    frames=FRAMES))
    p.save_config()
    shapes, rot, trans = _head(1)
    with p.store.transaction() as f:
        if calibrated:
            save_cameras(f, {"A_centre": cam})
        write_array(f, "/takes/T1/A_centre/landmarks", _noisy(cam, _world(shapes, rot, trans), 1).astype(np.float32),
                    units="px", stage="tracking")
    return p, rot


@pytest.mark.parametrize("calibrated", [True, False])
def test_one_camera_project_gets_monocular_pose(tmp_path, calibrated):
    p, rot = _one_camera_project(tmp_path / "p", calibrated)
    rep = run(p, JobContext())
    r = rep["takes"]["T1"]["A"]
    assert r["method"] == "monocular" and r["focal_guessed"] is (not calibrated)
    assert r["posed_share"] >= 0.95 and set(r["jitter_deg"]) == {"nod", "yaw", "roll"}
    pose = p.store.array("/takes/T1/A/pose")
    assert p.store.attrs("/takes/T1/A/pose")["method"] == "monocular"
    assert p.store.array("/takes/T1/A/pca").shape[0] == FRAMES
    err = mf.rms_after_mean_deg(pose[:, :3].astype(float), rot)
    print("one-camera error deg", calibrated, err, np.nanmean(pose[:, :3] - rot, 0))
    assert err.max() <= (1.5 if calibrated else 3.0), err
    if calibrated:  # relative to the neutral hold, so the mean is right too
        assert np.abs(np.nanmean(pose[:, :3] - rot, 0)).max() < 1.5
    from app.jobs.reconstruct_mono import pose_method

    assert pose_method(p, [("T1", "A")]) == "monocular"


def _three_view_project(root, fill: bool = True):
    cams = {}
    for c, pos in zip(rig(), ("left", "centre", "right"), strict=True):
        for s, shift in (("A", 0.0), ("B", 3000.0)):
            cams[f"{s}_{pos}"] = type(c)(f"{s}_{pos}", c.K, c.dist, c.R, c.t - c.R @ [shift, 0, 0], c.width,
                                         c.height)
    p = Project.create(root, dyadic_rig())
    p.add_take(Take("T1", frames=FRAMES))
    p.save_config()
    truth = {}
    with p.store.transaction() as f:
        save_cameras(f, cams)
        for k, s in enumerate(("A", "B")):
            shapes, rot, trans = _head(3 + k)
            world = _world(shapes, rot, trans) + [3000.0 * k, 0, 0]
            truth[s] = rot
            for pos in ("left", "centre", "right"):
                uv = _noisy(cams[f"{s}_{pos}"], world, 10 * k + len(pos), 0.3)
                if s == "A" and pos != "centre":
                    uv[60:90] = np.nan  # only the centre camera sees A's frames 60-89
                write_array(f, f"/takes/T1/{s}_{pos}/landmarks", uv.astype(np.float32), units="px", stage="tracking")
    return p, truth


def test_single_view_frames_get_a_flagged_monocular_pose(tmp_path):
    p, truth = _three_view_project(tmp_path / "p")
    rep = run(p, JobContext())
    flag = p.store.array("/takes/T1/A/pose_monocular").astype(bool)
    assert flag[60:90].all() and not flag[:60].any() and not flag[90:].any()
    pose = p.store.array("/takes/T1/A/pose").astype(float)
    assert np.isfinite(pose).all() and p.store.array("/takes/T1/A/pose_valid").all()
    d = pose[:, :3] - truth["A"]
    stereo_bias = d[~flag].mean(0)
    err = np.sqrt(((d[flag] - stereo_bias) ** 2).mean(0))  # against the truth, in the stereo path's frame
    assert err.max() < 1.5, err
    r = rep["takes"]["T1"]["A"]
    assert r["monocular_frames"] == 30 and set(r["monocular_sigma_deg_mean"]) == {"nod", "yaw", "roll"}
    assert p.store.array("/takes/T1/B/pose_monocular") is None  # B: every frame seen twice
    sigma = p.store.array("/takes/T1/A/pose_sigma")
    assert np.isfinite(sigma[flag]).all() and np.isnan(sigma[~flag]).all()


def test_single_view_fill_can_be_turned_off(tmp_path):
    p, _ = _three_view_project(tmp_path / "p")
    run(p, JobContext(), single_view_fill=False)
    assert np.isnan(p.store.array("/takes/T1/A/pose")[60:90]).all()
    assert p.store.array("/takes/T1/A/pose_monocular") is None


def test_reconstruction_panel_draws_the_sigma_band(tmp_path, window):
    pytest.importorskip("pytestqt")
    p, _ = _one_camera_project(tmp_path / "p", True)
    run(p, JobContext())
    assert window.open_project(p.root)
    panel = window.panels["Reconstruction"]
    panel.set_take("T1")
    pose = p.store.array("/takes/T1/A/pose").astype(float)
    sigma = p.store.array("/takes/T1/A/pose_sigma").astype(float)
    t, lo = panel.sigma_bands.lo[0].getData()
    _, hi = panel.sigma_bands.hi[0].getData()
    np.testing.assert_allclose(t, np.arange(FRAMES) / float(p.config.rig.frame_rate))
    np.testing.assert_allclose(lo, pose[:, 0] - sigma[:, 0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(hi, pose[:, 0] + sigma[:, 0], rtol=1e-5, atol=1e-5)
    assert panel.sigma_bands.monocular_frames >= 0.95 * FRAMES and "±1σ" in panel.sigma_bands.caption


def test_demo_centre_stream_as_one_camera(tracked_tiny_demo_base):
    """The tracked tiny demo's A_centre stream alone, with the generic face: nod, yaw, roll within 1.5 deg."""
    from app.jobs.reconstruct import load_landmarks
    from app.jobs.reconstruct_mono import TakeFit, _neutral, landmark_confidence, relative_pose
    from capture import groundtruth
    from geometry.monocular import fit
    from tracking.face_models import generic_model

    p = Project.open(tracked_tiny_demo_base)
    gt = groundtruth.load(p.root)
    take = sorted(p.config.takes)[0]
    cam, model = gt.cameras["A_centre"], generic_model()
    lm = load_landmarks(p, take, "A_centre", p.take(take).frames)
    tf = TakeFit(fit(lm, cam, model, landmark_confidence(p, take, "A_centre", lm), float(p.config.rig.frame_rate)),
                 cam, model)
    R_n, t_n, _ = _neutral({take: tf}, 10)
    _, pose6 = relative_pose(tf.pose, R_n, t_n, cam, cam.R.T, np.zeros(3))
    d = pose6[:, :3] - gt.pose[take]["A"][:, :3]
    ok = np.isfinite(d).all(1)
    assert ok.mean() > 0.8
    assert np.sqrt((d[ok] ** 2).mean(0)).max() <= 1.5
