"""Calibration solvers against known cameras: rendered footage end to end, and projected corners for the
error cases (too few views, degenerate views, a pair never seen together, outlier views)."""

from __future__ import annotations

import numpy as np
import pytest
from test_calib_fixtures import COLS, ROWS, SQUARE, H, W, make_cameras, make_rig

from geometry.board import board_points, detect
from geometry.calibrate import CalibOptions, calibrate_intrinsics, pair_from_cameras, solve_rig
from geometry.errors import InputError
from geometry.rotations import angle_between_deg, euler_to_matrix

PAIRS = [("L", "C"), ("C", "R")]
FAULTS = {3: "glare", 7: "blur", 11: "blur"}


@pytest.fixture(scope="module")
def rendered():
    """A rendered 3-camera session with glare and blur frames, detected and solved."""
    rig = make_rig(n_frames=28, seed=1, faults=FAULTS)
    corners, reasons = {}, {}
    for c in rig.cameras:
        ds = [detect(im, COLS, ROWS) for im in rig.images[c]]
        corners[c], reasons[c] = [d.corners for d in ds], [d.reason for d in ds]
    sol = solve_rig(corners, reasons, {c: (W, H) for c in rig.cameras}, COLS, ROWS, SQUARE, PAIRS)
    return rig, sol, reasons


def test_rendered_rig_matches_ground_truth(rendered):
    rig, sol, _ = rendered
    for name, cam in sol.cameras.items():
        g = rig.cameras[name]
        assert abs(cam.K[0, 0] / g.K[0, 0] - 1) < 0.005
        assert abs(cam.K[1, 1] / g.K[1, 1] - 1) < 0.005
        assert np.abs(cam.K[:2, 2] - g.K[:2, 2]).max() < 2.0
        assert abs(cam.dist[0] - g.dist[0]) < 0.02
        assert sol.rms_px[name] < 0.5
    for key, p in sol.pairs.items():
        a, b = key.split("-")
        Rg, Tg = pair_from_cameras(rig.cameras[a], rig.cameras[b])
        assert abs(np.linalg.norm(p.T) - np.linalg.norm(Tg)) < 1.0
        assert angle_between_deg(p.R, Rg) < 0.2
        assert p.rms_px < 0.5


def test_faulty_frames_rejected_with_reasons(rendered):
    _, sol, reasons = rendered
    for cam in sol.verdicts:
        assert sol.verdicts[cam][3] == "not found"  # glare breaks the detection
        assert sol.verdicts[cam][7] in ("blurred", "not found")
        assert sol.verdicts[cam][11] in ("blurred", "not found")
    assert sum(sol.verdicts[c][f] == "blurred" for c in sol.verdicts for f in (7, 11)) >= 4
    used = [f for f, v in enumerate(sol.verdicts["C"]) if v is None]
    assert len(used) == sol.views_used["C"] and not set(used) & set(FAULTS)


def _projected_views(poses, cam, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    obj = board_points(COLS, ROWS, SQUARE)
    return [cam.project(obj @ R.T + t) + rng.normal(0, noise, (len(obj), 2)) for R, t in poses]


def _poses(n, seed=0, tilt=35.0):
    rng = np.random.default_rng(seed)
    centre = np.array([(COLS - 1) * SQUARE / 2, (ROWS - 1) * SQUARE / 2, 0])
    out = []
    for _ in range(n):
        R = euler_to_matrix(np.array([rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), rng.uniform(-20, 20)]))
        out.append((R, np.array([rng.uniform(-50, 50), rng.uniform(-100, 100), rng.uniform(-100, 50)])
                    - R @ centre))
    return out


def test_outlier_view_is_flagged_and_dropped():
    cam = make_cameras(2)["C"]
    views = _projected_views(_poses(15, seed=2), cam)
    views[4] = views[4] + np.random.default_rng(9).normal(0, 3.0, views[4].shape)
    res = calibrate_intrinsics(views, board_points(COLS, ROWS, SQUARE), (W, H), name="C")
    assert res.outliers == [4]
    assert 4 not in res.used
    assert abs(res.camera.K[0, 0] / cam.K[0, 0] - 1) < 0.005


def test_options_fix_aspect_and_skew():
    cam = make_cameras(2)["C"]
    views = _projected_views(_poses(15, seed=4), cam)
    obj = board_points(COLS, ROWS, SQUARE)
    fixed = calibrate_intrinsics(views, obj, (W, H), options=CalibOptions(fix_aspect=True))
    assert fixed.camera.K[0, 0] == pytest.approx(fixed.camera.K[1, 1])
    skew = calibrate_intrinsics(views, obj, (W, H), options=CalibOptions(zero_skew=False))
    assert abs(skew.camera.K[0, 1]) < 0.5  # true skew is zero; estimating it must not invent one
    assert abs(skew.camera.K[0, 0] / cam.K[0, 0] - 1) < 0.005


def test_distortion_terms_option():
    cam = make_cameras(2)["C"]
    views = _projected_views(_poses(15, seed=4), cam)
    obj = board_points(COLS, ROWS, SQUARE)
    k1_only = calibrate_intrinsics(views, obj, (W, H), options=CalibOptions(dist_terms=1)).camera
    assert np.all(k1_only.dist[1:] == 0)  # k2, p1, p2, k3 held at zero (a long lens: only k1 is observable)
    assert abs(k1_only.dist[0] - cam.dist[0]) < 0.02
    four = calibrate_intrinsics(views, obj, (W, H), options=CalibOptions(dist_terms=4)).camera
    assert four.dist[4] == 0 and np.any(four.dist[1:4] != 0)
    none = calibrate_intrinsics(views, obj, (W, H), options=CalibOptions(dist_terms=0)).camera
    assert np.all(none.dist == 0)


def test_too_few_views_is_an_input_error():
    cam = make_cameras(2)["C"]
    with pytest.raises(InputError, match="too few usable board views"):
        calibrate_intrinsics(_projected_views(_poses(2), cam), board_points(COLS, ROWS, SQUARE), (W, H))


def test_fronto_parallel_views_are_degenerate():
    cam = make_cameras(2)["C"]
    R_face = cam.R.T  # board axes aligned with the camera's: fronto-parallel
    obj = board_points(COLS, ROWS, SQUARE)
    poses = [(R_face, cam.centre_mm + cam.R.T @ np.array([dx, dy, 700.0]) - R_face @ obj.mean(axis=0))
             for dx, dy in [(-60, -80), (40, 90), (0, 0), (50, -40), (-30, 60), (20, 20)]]
    with pytest.raises(InputError, match="fronto-parallel"):
        calibrate_intrinsics(_projected_views(poses, cam), obj, (W, H), name="C")


def test_pair_never_seen_together_is_an_input_error():
    cams = make_cameras(3)
    poses = _poses(16, seed=5)
    corners = {n: _projected_views(poses, c) for n, c in cams.items() if n in ("L", "C")}
    # L sees the board only in the first half, C only in the second half
    reasons = {"L": [None] * 8 + ["not found"] * 8, "C": ["not found"] * 8 + [None] * 8}
    for n in corners:
        corners[n] = [c if r is None else None for c, r in zip(corners[n], reasons[n])]
    with pytest.raises(InputError, match="never seen whole by both cameras"):
        solve_rig(corners, reasons, {"L": (W, H), "C": (W, H)}, COLS, ROWS, SQUARE, [("L", "C")])


def test_solve_is_deterministic_and_relabelled_views_agree():
    cams = make_cameras(4)
    poses = _poses(14, seed=6)
    corners = {n: _projected_views(poses, c, seed=i) for i, (n, c) in enumerate(cams.items())}
    # relabel C's corners the other way round in some frames, as a detector may on a symmetric board
    for f in (1, 5, 9):
        corners["C"][f] = corners["C"][f][::-1].copy()
    reasons = {n: [None] * 14 for n in cams}
    sizes = {n: (W, H) for n in cams}
    a = solve_rig(corners, reasons, sizes, COLS, ROWS, SQUARE, PAIRS)
    b = solve_rig(corners, reasons, sizes, COLS, ROWS, SQUARE, PAIRS)
    for n in cams:
        np.testing.assert_array_equal(a.cameras[n].K, b.cameras[n].K)
    Rg, Tg = pair_from_cameras(cams["L"], cams["C"])
    assert np.linalg.norm(a.pairs["L-C"].T - Tg) < 1.0
    assert max(a.rms_px.values()) < 0.2
