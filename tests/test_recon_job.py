"""The reconstruction stage on a small hand-built project with known truth: store outputs, report, errors,
CLI commands and exports."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest
from test_recon_fixtures import face, rig, world_shapes

from app.demo.scoring.reconstruction import score
from app.jobs import reconstruct
from app.jobs.base import JobContext
from capture.calibration_store import save_cameras
from capture.project import Project, Take
from capture.rig import dyadic_rig
from capture.store import write_array
from geometry.camera import Camera
from geometry.errors import InputError
from geometry.rotations import euler_to_matrix, matrix_to_euler

FRAMES = 60
NEUTRAL = 12


def run(project, ctx, **overrides):
    """The reconstruction stage's run with the project's settings and `overrides`, as its JSON."""
    return reconstruct.run(ctx, project, reconstruct.Settings.for_project(project, **overrides)).to_json()


def _rot_y(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _cameras() -> tuple[dict[str, Camera], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """A's cameras as in the fixture rig; B's the same rig turned 180 degrees and 3.2 m away."""
    base = rig()
    seat = {"A": (np.eye(3), np.zeros(3)), "B": (_rot_y(180.0), np.array([0.0, 0.0, -3200.0]))}
    cams = {}
    for s, (G, g) in seat.items():
        for c, pos in zip(base, ("left", "centre", "right"), strict=True):
            R = c.R @ G.T
            cams[f"{s}_{pos}"] = Camera(f"{s}_{pos}", c.K, c.dist, R, c.t - R @ g, c.width, c.height)
    return cams, seat


def _truth(rng: np.random.Generator) -> dict:
    """Per subject: head (centred), deformation, pose (neutral for the first frames) and world shapes."""
    out = {}
    cams, seat = _cameras()
    for s, (G, g) in seat.items():
        head = face(rng)
        head -= head.mean(0)
        deform = np.zeros((FRAMES, 68, 3))
        mouth = np.arange(48, 68)
        deform[NEUTRAL:, mouth, 1] = rng.uniform(0, 10, (FRAMES - NEUTRAL, 1))  # jaw opening
        deform[NEUTRAL:, 17:27, 1] = -rng.uniform(0, 4, (FRAMES - NEUTRAL, 1))  # brows
        ang = np.zeros((FRAMES, 3))
        trans = np.zeros((FRAMES, 3))
        ang[NEUTRAL:] = rng.uniform(-25, 25, (FRAMES - NEUTRAL, 3))
        trans[NEUTRAL:] = rng.normal(size=(FRAMES - NEUTRAL, 3)) * 15
        seat_shapes = world_shapes(head + deform, ang, trans)
        out[s] = {"head": head, "shapes_head": head + deform, "ang": ang, "trans": trans,
                  "world": seat_shapes @ G.T + g}
    return out


@pytest.fixture
def project(tmp_path):
    """A dyadic project with one take, calibration and projected landmarks for every camera."""
    rng = np.random.default_rng(0)
    cams, _ = _cameras()
    truth = _truth(rng)
    p = Project.create(tmp_path / "proj", dyadic_rig())
    p.add_take(Take("T1", frames=FRAMES))
    p.save_config()
    with p.store.transaction() as f:
        save_cameras(f, cams)
        for name, cam in cams.items():
            uv = cam.project(truth[name[0]]["world"])
            write_array(f, f"/takes/T1/{name}/landmarks", uv.astype(np.float32), units="px", stage="tracking")
    return types.SimpleNamespace(project=p, truth=truth, cams=cams)


def test_reconstruction_recovers_pose_deformation_and_points(project) -> None:
    p, truth = project.project, project.truth
    rep = run(p, JobContext())
    for s in ("A", "B"):
        t = truth[s]
        shape3d = p.store.array(f"/takes/T1/{s}/shape3d")
        assert np.abs(shape3d - t["world"]).max() < 0.01
        pose = p.store.array(f"/takes/T1/{s}/pose")
        assert np.abs(pose[:, :3] - t["ang"]).max() < 0.01
        assert np.abs(pose[:, 3:] - t["trans"]).max() < 0.01
        deformation = p.store.array(f"/takes/T1/{s}/deformation")
        assert np.abs(deformation - t["shapes_head"]).max() < 0.01
        assert p.store.array(f"/takes/T1/{s}/pca").shape == (FRAMES, 8)
        ref_attrs = p.store.attrs(f"/subjects/{s}/reference")
        assert list(ref_attrs["stable_points"]) == [27, 28, 29, 30, 36, 39, 42, 45]
        span = rep["subjects"][s]["reference_span"]
        assert span["stop"] <= NEUTRAL and span["auto"]
        r = rep["takes"]["T1"][s]
        assert r["reproj_err_px_mean"] < 0.01 and r["frames"]["no_pose"] == 0
        assert r["pose"]["yaw_deg"]["max"] == pytest.approx(t["ang"][:, 1].max(), abs=0.01)
        assert rep["subjects"][s]["pca_variance_kept"] > 0.999  # two deformation modes only
        resid = p.store.array(f"/takes/T1/{s}/stable_residual_mm")
        assert rep["subjects"][s]["stable_residual_mm_mean"] == pytest.approx(np.nanmean(resid), rel=1e-5)
    assert json.dumps(rep)  # the report is plain JSON


def test_single_view_point_is_nan_and_counted(project) -> None:
    p = project.project
    with p.store.transaction() as f:
        for cam in ("A_centre", "A_right"):
            lm = f[f"/takes/T1/{cam}/landmarks"]
            a = lm[()]
            a[30, 50] = np.nan
            lm[...] = a
    rep = run(p, JobContext())
    assert rep["takes"]["T1"]["A"]["points"]["single_view"] == 1
    shape3d = p.store.array("/takes/T1/A/shape3d")
    assert np.isnan(shape3d[30, 50]).all() and np.isfinite(shape3d[30, 49]).all()
    assert np.isnan(p.store.array("/takes/T1/A/pca")[30]).all()  # downstream sees NaN, and a count says so
    assert p.store.array("/takes/T1/A/pose_valid")[30] == 1


def test_missing_calibration_is_a_clear_error(tmp_path) -> None:
    p = Project.create(tmp_path / "p", dyadic_rig())
    p.add_take(Take("T1", frames=5))
    with pytest.raises(InputError, match="no calibration for camera.*A_left.*headpose calibrate"):
        run(p, JobContext())


def test_reference_span_with_nan_is_a_clear_error(project) -> None:
    p = project.project
    with p.store.transaction() as f:
        for cam in ("A_left", "A_centre", "A_right"):
            lm = f[f"/takes/T1/{cam}/landmarks"]
            a = lm[()]
            a[3, 10] = np.nan
            lm[...] = a
    before = p.store.array("/takes/T1/A_left/landmarks")
    with pytest.raises(InputError, match="subject A, take T1: neutral span 0:10 has missing points.*frame 3"):
        run(p, JobContext(), reference={"A": {"take": "T1", "start": 0, "stop": 10}})
    np.testing.assert_array_equal(p.store.array("/takes/T1/A_left/landmarks"), before)  # nothing lost
    assert not p.store.exists("/takes/T1/A/pose")


def test_score_is_zero_against_a_truth_with_other_head_axes(project) -> None:
    """The truth may define its head frame differently (here rotated by Q): scoring fits that offset once."""
    p, truth = project.project, project.truth
    from app.demo.scoring.reconstruction import run_results

    res = run_results(p, JobContext(), None, None)
    Q = euler_to_matrix(np.array([5.0, -8.0, 3.0]))
    _, seat = _cameras()
    gt = types.SimpleNamespace(reference_shape={}, shape3d_world={"T1": {}}, shape3d_head={"T1": {}},
                               pose={"T1": {}})
    for s, t in truth.items():
        gt.reference_shape[s] = t["head"] @ Q  # Q^T head, as rows
        gt.shape3d_world["T1"][s] = t["world"]
        gt.shape3d_head["T1"][s] = t["shapes_head"] @ Q
        R_gt = euler_to_matrix(t["ang"]) @ Q
        gt.pose["T1"][s] = np.column_stack([matrix_to_euler(R_gt), t["trans"]])
    sc = score(res, gt, seat)
    assert sc["point_err_mm_mean"] < 0.01
    assert sc["pose_err_deg_max_axis"] < 0.01
    assert sc["translation_err_mm"] < 0.01
    assert sc["deformation_err_mm"] < 0.01
    gt.pose["T1"]["A"] = gt.pose["T1"]["A"] + [0.5, 0, 0, 0, 0, 0]
    # a real pose error is not absorbed: 0.5 deg on A's nod, none on B's, pooled RMS
    assert score(res, gt, seat)["pose_err_deg_max_axis"] == pytest.approx(0.5 / np.sqrt(2), abs=0.01)


def test_cli_reconstruct_and_exports(project, capsys) -> None:
    from app.cli import main
    from capture.motion_export import read_bvh_motion, read_pose_csv

    root = str(project.project.root)
    assert main(["reconstruct", root, "--json", "--export", "csv", "--export", "bvh", "--export", "c3d"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["takes"]["T1"]["B"]["reproj_err_px_p95"] < 0.01
    pose = Project.open(root).store.array("/takes/T1/A/pose")
    np.testing.assert_allclose(read_pose_csv(project.project.root / "exports" / "T1_A_pose.csv"), pose, atol=1e-5)
    bvh, fps = read_bvh_motion(project.project.root / "exports" / "T1_A_pose.bvh")
    assert fps == pytest.approx(60000 / 1001, rel=1e-6)
    np.testing.assert_allclose(bvh, pose, atol=1e-3)
    import c3d

    with open(project.project.root / "exports" / "T1_A_points.c3d", "rb") as fh:
        frames = list(c3d.Reader(fh).read_frames())
    assert len(frames) == FRAMES
    np.testing.assert_allclose(frames[20][1][:, :3], project.truth["A"]["world"][20], atol=0.02)
    assert main(["reconstruct", root, "--take", "nope"]) == 1


def test_cli_pose_from_shapes(tmp_path, capsys) -> None:
    from app.cli import main

    rng = np.random.default_rng(3)
    t = _truth(rng)["A"]
    src = tmp_path / "shapes.npz"
    np.savez(src, shapes=t["world"])
    out = tmp_path / "pose.npz"
    assert main(["pose-from-shapes", str(src), "--reference", f"0:{NEUTRAL}", "--stable", "27,28,39,42",
                 "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"]["posed"] == FRAMES
    with np.load(out) as z:
        assert np.abs(z["rotation"] - t["ang"]).max() < 1e-6
        assert np.abs(z["translation"] - t["trans"]).max() < 1e-6
        assert z["deformation"].shape == (FRAMES, 68, 3)
    assert main(["pose-from-shapes", str(src), "--out", str(out), "--force"]) == 0  # auto reference and stable points
    with np.load(out) as z:
        assert np.abs(z["rotation"] - t["ang"]).max() < 1e-6
    bad = tmp_path / "bad.npz"
    np.savez(bad, points=t["world"])
    assert main(["pose-from-shapes", str(bad), "--out", str(out), "--force"]) == 1
    assert "no 'shapes' array" in capsys.readouterr().err


def test_one_subject_rerun_keeps_the_other_subjects_settings(project) -> None:
    """The GUI re-runs reconstruction with subject A's span and stable points; B's own settings still hold."""
    p = project.project
    p.config.stages["reconstruct"] = {
        "reference": {"A": {"take": "T1", "start": 0, "stop": 10}, "B": {"take": "T1", "start": 1, "stop": 11}},
        "stable": {"B": [27, 28, 29, 30, 39, 42]}}
    p.save_config()
    rep = run(p, JobContext(), reference={"A": {"take": "T1", "start": 2, "stop": 12}},
              stable={"A": [27, 28, 29, 30, 36, 45]})
    b = rep["subjects"]["B"]["reference_span"]
    assert (b["start"], b["stop"], b["auto"]) == (1, 11, False)
    assert list(p.store.attrs("/subjects/B/reference")["stable_points"]) == [27, 28, 29, 30, 39, 42]
    a = rep["subjects"]["A"]["reference_span"]
    assert (a["start"], a["stop"]) == (2, 12)
    assert list(p.store.attrs("/subjects/A/reference")["stable_points"]) == [27, 28, 29, 30, 36, 45]
    assert Project.open(p.root).config.stages["reconstruct"]["stable"] == {"B": [27, 28, 29, 30, 39, 42]}


def test_weak_views_count_less_and_disagreeing_views_are_reweighted(project) -> None:
    """A_right's frames 20-39 are 'uncertain' and off by 2 px; in 30-39 A_left is uncertain and off too. The
    status weights (weak views at 0.3 beside confident ones) and the robust reweighting bring the pose error of
    frames 20-29 well below equal weighting's, with the rest of the take exact either way."""
    from capture.store import STATUS

    p, truth = project.project, project.truth
    rng = np.random.default_rng(3)
    with p.store.transaction() as f:
        for cam, frames in (("A_right", slice(20, 40)), ("A_left", slice(30, 40))):
            lm = f[f"/takes/T1/{cam}/landmarks"][()]
            lm[frames] += rng.normal(0, 2.0, lm[frames].shape).astype(np.float32)
            f[f"/takes/T1/{cam}/landmarks"][...] = lm
            status = np.full(FRAMES, STATUS["tracked"], np.uint8)
            status[frames] = STATUS["uncertain"]
            write_array(f, f"/takes/T1/{cam}/status", status, units="", stage="tracking")

    def pose_err(**kw) -> np.ndarray:
        run(p, JobContext(), **kw)
        pose = p.store.array("/takes/T1/A/pose")[:, :3].astype(float)
        return np.sqrt(((pose - truth["A"]["ang"]) ** 2).mean(1))

    equal = pose_err(weak_view_weight=1.0, robust_px=0.0)
    status_only = pose_err(robust_px=0.0)
    both = pose_err()
    rms = {k: [np.sqrt((x[lo:hi] ** 2).mean()) for lo, hi in ((20, 30), (30, 40))]
           for k, x in (("equal", equal), ("status", status_only), ("both", both))}
    assert rms["status"][0] < 0.7 * rms["equal"][0] and rms["both"][0] < 0.25 * rms["equal"][0], rms
    # one confident view: the weak pair alone gives the depth, whatever their weight, so no better, and no worse
    assert np.isfinite(both[30:40]).all() and rms["both"][1] < 1.2 * rms["equal"][1], rms
    for x in (equal, status_only, both):
        assert x[:20].max() < 0.01 and x[40:].max() < 0.01


def test_status_weights_rule() -> None:
    """Weak views weigh `weak_weight` only where a confident view sees the frame; 1 everywhere else."""
    from capture.store import STATUS

    T, U, F = STATUS["tracked"], STATUS["uncertain"], STATUS["failed"]
    lm = [np.ones((4, 3, 2)) for _ in range(3)]
    lm[2][3] = np.nan  # view 2 sees nothing in frame 3
    st = [np.array([U, U, U, U]), np.array([T, U, U, U]), np.array([T, F, U, T])]
    w = reconstruct.status_weights(lm, st, 0.3)
    assert w[:, 0].tolist() == [0.3, 1.0, 1.0]  # confident views beside it
    assert w[:, 1].tolist() == [1.0, 1.0, 1.0]  # no confident view (view 2 failed): all equal
    assert w[:, 2].tolist() == [1.0, 1.0, 1.0]  # all weak: equal
    assert w[:, 3].tolist() == [1.0, 1.0, 1.0]  # view 2 sees nothing: no confident view


def test_robust_weights_count_a_disagreeing_view_less() -> None:
    """Cauchy weights of each view's RMS reprojection error over a frame's points; 1 where unseen."""
    err = np.array([[[0.0, 0.0]], [[0.5, 0.5]], [[np.nan, np.nan]]])  # V=3, one frame, two points
    w = reconstruct.robust_weights(err, 0.5)
    assert np.allclose(w[:, 0], [1.0, 0.5, 1.0])
