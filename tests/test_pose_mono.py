"""Monocular head pose against the truth: realistic moving 120-point faces (tests/mono_faces.py) projected,
distortion included, through the left camera of OpenCV's real stereo chequerboard set as `headpose calibrate`
solves it (solved here, never cached), the face 0.6 m in front; each clip fitted with a model from the same
subject's other clips. Also the generic iBUG 68 face on demo-style heads, the sigma coverage, the smoother
against a plain Kalman loop, and the `pose-from-landmarks` command."""

from __future__ import annotations

import json
from pathlib import Path

import mono_faces as mf
import numpy as np
import pytest

from geometry import face_model, monocular
from geometry.camera import Camera

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "calibration" / "opencv-stereo-left-right"


@pytest.fixture(scope="session")
def left_camera() -> Camera:
    """The real left camera, solved from its 13 chequerboard views the way `headpose calibrate` does."""
    if not DATA.is_dir():
        pytest.skip("../shared/data/calibration/opencv-stereo-left-right is not present")
    import cv2

    from geometry.board import board_points, detect
    from geometry.calibrate import calibrate_intrinsics

    views, size = [], None
    for f in sorted(DATA.glob("left*.jpg")):
        img = cv2.imread(str(f))
        size = (img.shape[1], img.shape[0])
        d = detect(img, 9, 6)
        if d.usable:
            views.append(np.asarray(d.corners, float).reshape(-1, 2))
    return calibrate_intrinsics(views, board_points(9, 6, 30.0), size, name="left").camera


@pytest.fixture(scope="module")
def subject_clips():
    """Three clips of one subject (6 s each at 25 fps)."""
    verts, basis = mf.subject_mesh(0)
    return [mf.clip(verts, basis, seed, 150) for seed in (11, 12, 13)]


def _model_without(clips, k: int) -> face_model.FaceModel:
    """A subject model from every clip but k: reference = a neutral span of one, shapes = all frames."""
    others = [c[0] for j, c in enumerate(clips) if j != k]
    return face_model.from_shapes(mf.neutral_reference(others[0]), np.concatenate(others)[::2])


def test_face_is_about_110_px_wide(left_camera, subject_clips):
    shapes, rot, trans = subject_clips[0]
    uv = mf.project(left_camera, shapes[:1], rot[:1] * 0, trans[:1] * 0)
    width = np.ptp(uv[0, :17, 0])  # the jaw line, ear to ear
    assert 95 < width < 130


@pytest.mark.parametrize("noise_px,limit_deg", [(0.5, 1.0), (1.5, 3.0)])
def test_subject_model_recovers_rotation(left_camera, subject_clips, noise_px, limit_deg):
    errs, cover = [], []
    for k in (0, 1):
        shapes, rot, trans = subject_clips[k]
        uv = mf.project(left_camera, shapes, rot, trans, noise_px=noise_px, seed=k)
        pose = monocular.fit(uv, left_camera, _model_without(subject_clips, k), fps=mf.FPS)
        assert (pose.status != monocular.FAILED).all()
        errs.append(mf.rms_after_mean_deg(pose.angles_deg, rot))
        d = pose.angles_deg - rot
        cover.append(np.mean(np.abs(d - d.mean(0)) < pose.rotation_sigma_deg))
        assert pose.noise_px == pytest.approx(noise_px, rel=0.25)  # the tracker noise is estimated
    errs = np.array(errs)
    assert errs.max() <= limit_deg, errs
    assert 0.55 <= np.mean(cover) <= 0.82, cover  # sigma covers the true error about 68 % of the time


def test_joint_shape_beats_rigid_model(left_camera, subject_clips):
    shapes, rot, trans = subject_clips[0]
    uv = mf.project(left_camera, shapes, rot, trans, noise_px=0.5, seed=3)
    model = _model_without(subject_clips, 0)
    joint = mf.rms_after_mean_deg(monocular.fit(uv, left_camera, model).angles_deg, rot)
    rigid = mf.rms_after_mean_deg(monocular.fit(uv, left_camera, face_model.from_shapes(model.reference_mm)
                                                ).angles_deg, rot)
    assert joint.max() < rigid.max()


def test_generic_face_on_demo_heads(left_camera):
    from capture.synthetic.face import make_face
    from tracking.face_models import generic_model

    model = generic_model("ibug68")
    for seed, subject in ((5, "A"), (6, "B")):
        face = make_face(subject, np.random.default_rng(seed))
        shapes, rot, trans = mf.clip(face.reference, face.basis[:, :68], 40 + seed, 150)
        uv = mf.project(left_camera, shapes, rot, trans, noise_px=0.5, seed=seed)
        pose = monocular.fit(uv, left_camera, model)
        assert mf.rms_after_mean_deg(pose.angles_deg, rot).max() <= 3.0


def test_missing_points_and_frames(left_camera, subject_clips):
    shapes, rot, trans = subject_clips[1]
    uv = mf.project(left_camera, shapes, rot, trans, noise_px=0.5, seed=9)
    uv[:, 48:68] = np.nan  # the mouth is hidden throughout
    uv[40:45] = np.nan  # five frames lost
    conf = np.ones(uv.shape[:2])
    conf[60:70, :17] = 0.0  # the jaw line is not trusted there
    pose = monocular.fit(uv, left_camera, _model_without(subject_clips, 1), conf)
    assert (pose.status[40:45] == monocular.FAILED).all() and np.isnan(pose.angles_deg[40:45]).all()
    ok = pose.status != monocular.FAILED
    assert ok.sum() == len(uv) - 5
    assert mf.rms_after_mean_deg(pose.angles_deg, rot).max() < 1.5


def test_rts_smoother_matches_a_plain_kalman_loop():
    rng = np.random.default_rng(1)
    T, dt = 300, 1 / 25
    z = np.cumsum(rng.normal(0, 1, (T, 2)), 0) + rng.normal(0, 0.5, (T, 2))
    var = rng.uniform(0.1, 0.5, (T, 2))
    var[50:60, 0] = np.nan
    xs, vs = monocular.rts_smooth(z, var, 25.0, 4.0, chunk=32)
    q = np.array([np.nanmedian(var[:, d]) for d in range(2)]) * dt * (2 * np.pi * 4.0) ** 4
    for d in range(2):  # textbook matrix form, whole series at once
        F = np.array([[1, dt], [0, 1.0]])
        Q = q[d] * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        x, P = np.zeros(2), np.diag([1e8, 1e8])
        xp, Pp, xf, Pf = [], [], [], []
        for k in range(T):
            if k:
                x, P = F @ x, F @ P @ F.T + Q
            xp.append(x)
            Pp.append(P)
            if np.isfinite(var[k, d]):
                S = P[0, 0] + var[k, d]
                Kg = P[:, 0] / S
                x = x + Kg * (z[k, d] - x[0])
                P = P - np.outer(Kg, P[0])
            xf.append(x)
            Pf.append(P)
        xs_ref, Ps_ref = [xf[-1]], [Pf[-1]]
        for k in range(T - 2, -1, -1):
            C = Pf[k] @ F.T @ np.linalg.inv(Pp[k + 1])
            xs_ref.insert(0, xf[k] + C @ (xs_ref[0] - xp[k + 1]))
            Ps_ref.insert(0, Pf[k] + C @ (Ps_ref[0] - Pp[k + 1]) @ C.T)
        assert np.abs(xs[:, d] - [v[0] for v in xs_ref]).max() < 1e-4  # chunk margins: negligible
        assert np.allclose(vs[:, d], [p[0, 0] for p in Ps_ref], rtol=1e-4)


def test_pose_from_landmarks_command(tmp_path, left_camera, subject_clips, capsys):
    from app.cli import main
    from capture.calibration_io import write_yaml

    shapes, rot, trans = subject_clips[2]
    uv = mf.project(left_camera, shapes, rot, trans, noise_px=0.5, seed=2)
    status = np.array(["tracked"] * len(uv))
    status[10] = "failed"
    np.savez(tmp_path / "lm.npz", landmarks_px=uv, status=status, fps=np.array(25.0))
    others = [subject_clips[0][0], subject_clips[1][0]]
    np.savez(tmp_path / "model.npz", reference=mf.neutral_reference(others[0]), shapes=np.concatenate(others))
    write_yaml(tmp_path / "cam.yaml", left_camera)
    rc = main(["pose-from-landmarks", str(tmp_path / "lm.npz"), "--camera", str(tmp_path / "cam.yaml"),
               "--model", str(tmp_path / "model.npz"), "--out", str(tmp_path / "pose.npz"), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["share_ok"] > 0.95 and not summary["focal_guessed"]
    assert set(summary["sigma_deg_p95"]) == {"nod", "yaw", "roll"} and summary["reproj_err_px_mean"] < 1.5
    with np.load(tmp_path / "pose.npz") as z:
        assert z["rotation"].shape == (len(uv), 3) and z["rotation_matrix"].shape == (len(uv), 3, 3)
        assert z["translation_mm"].shape == (len(uv), 3) and z["rotation_sigma_deg"].shape == (len(uv), 3)
        assert z["status"][10] == "failed"
        assert mf.rms_after_mean_deg(z["rotation"], rot).max() < 1.0
        assert abs(np.nanmedian(z["translation_mm"][:, 2]) - 600) < 30
    # without a calibration: a guessed focal length, flagged; a wrong model: one line, no traceback
    rc = main(["pose-from-landmarks", str(tmp_path / "lm.npz"), "--focal-px", "530", "--image-size", "640x480",
               "--model", str(tmp_path / "model.npz"), "--out", str(tmp_path / "p2.npz"), "--json"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["focal_guessed"] is True
    rc = main(["pose-from-landmarks", str(tmp_path / "lm.npz"), "--focal-px", "530", "--markup", "ibug68",
               "--out", str(tmp_path / "p3.npz")])
    err = capsys.readouterr().err
    assert rc != 0 and "120 points" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    (tmp_path / "bad.npz").write_text("not a model")
    rc = main(["pose-from-landmarks", str(tmp_path / "lm.npz"), "--focal-px", "530", "--model",
               str(tmp_path / "bad.npz"), "--out", str(tmp_path / "p4.npz")])
    err = capsys.readouterr().err
    assert rc == 1 and "cannot read as a model .npz" in err and len(err.strip().splitlines()) == 1
