"""Calibration uncertainty: the σ the joint solve reports agree with OpenCV's own estimate on a
one-camera problem and with the scatter of repeated solves under fresh corner noise (Monte Carlo), and a
poorly pinned camera gets a warning naming it and the part of the image its views miss."""

from __future__ import annotations

import cv2
import numpy as np
from test_calib_fixtures import COLS, ROWS, SQUARE, H, W, board_pose, make_cameras

from geometry.board import board_points
from geometry.calibrate import (
    CalibOptions,
    Observation,
    bundle_adjust,
    coverage_gaps,
    pair_uncertainty,
    solve_rig,
)

OPT = CalibOptions(dist_terms=4)  # the fixture cameras have k1 k2 p1 p2
OBJ = board_points(COLS, ROWS, SQUARE)


def _corners(cam, poses, rng, noise_px):
    """True corners of every pose in one camera, plus Gaussian noise."""
    return [cam.project(OBJ @ R.T + t) + rng.normal(0, noise_px, (len(OBJ), 2)) for R, t in poses]


def test_intrinsics_sigma_matches_opencv_on_one_camera():
    rng = np.random.default_rng(2)
    cam = make_cameras(2, ("L", "C"))["C"]
    poses = [board_pose(rng) for _ in range(10)]
    views = _corners(cam, poses, rng, 0.2)
    sol = solve_rig({"C": views}, {"C": [None] * 10}, {"C": (W, H)}, COLS, ROWS, SQUARE, [], options=OPT)
    flags = cv2.CALIB_FIX_K3
    *_, sd, _, _ = cv2.calibrateCameraExtended([OBJ.astype(np.float32)] * 10, [v.astype(np.float32) for v in views],
                                               (W, H), cam.K.copy(), np.zeros(5), flags=flags)
    ours = [sol.std["C"][k] for k in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")]
    assert np.allclose(ours, sd.ravel()[:8], rtol=0.05), (ours, sd.ravel()[:8])


def test_sigma_matches_monte_carlo_scatter():
    rng = np.random.default_rng(0)
    cams = make_cameras(4, ("L", "C"))
    poses = [board_pose(rng) for _ in range(8)]
    cx, base, sd_cx, sd_base = [], [], [], []
    for _ in range(10):
        obs = [Observation(n, f, c) for n in cams for f, c in enumerate(_corners(cams[n], poses, rng, 0.3))]
        rig = bundle_adjust(cams, obs, OBJ, dict(enumerate(poses)), reference="L", options=OPT)
        cx.append([rig.cameras[n].K[0, 2] for n in cams])
        base.append(np.linalg.norm(rig.cameras["C"].centre_mm - rig.cameras["L"].centre_mm))
        sd_cx.append([rig.intrinsics_std[n]["cx"] for n in cams])
        sd_base.append(pair_uncertainty(rig, "L", "C")[0])
    ratio_cx = np.std(cx, axis=0, ddof=1) / np.mean(sd_cx, axis=0)
    ratio_base = np.std(base, ddof=1) / np.mean(sd_base)
    assert np.all((ratio_cx > 0.5) & (ratio_cx < 1.6)), ratio_cx   # 10 samples: the scatter is known to ±25 %
    assert 0.5 < ratio_base < 1.6, ratio_base


def test_poorly_pinned_camera_is_named_with_its_gap():
    rng = np.random.default_rng(6)
    cam = make_cameras(6, ("L", "C"))["C"]
    cam.dist[2:] = 0  # a lens without decentering, solved as such: the principal point is then well pinned
    poses = [board_pose(rng) for _ in range(14)]
    good = _corners(cam, poses, rng, 0.05)
    left = np.argsort([c[:, 0].mean() for c in good])[:5]
    poor = [c if f in left else None for f, c in enumerate(_corners(cam, poses, rng, 0.05))]  # its left only
    corners = {"good": good, "poor": poor}
    reasons = {n: [None if c is not None else "not found" for c in v] for n, v in corners.items()}
    sol = solve_rig(corners, reasons, {n: (W, H) for n in corners}, COLS, ROWS, SQUARE, [],
                    options=CalibOptions(dist_terms=2, decentering_prior=0.0))
    assert sol.std["poor"]["cx"] > 1.0 > sol.std["good"]["cx"], sol.std
    text = [w for w in sol.warnings if w.startswith("poor's principal point")]
    assert len(text) == 1 and "right" in text[0], sol.warnings
    assert not any(w.startswith("good's") for w in sol.warnings)


def test_coverage_gaps_name_the_empty_parts():
    pts = np.random.default_rng(0).uniform([0, 0], [W / 2, H], (500, 2))  # left half only
    gaps = coverage_gaps([pts], W, H)
    assert set(gaps) == {"top-right corner", "right edge", "bottom-right corner"}


def test_uncertainty_round_trips_through_the_store_into_info(tmp_path):
    from app.jobs.calibrate import info_section
    from capture.calibration_store import PairCalibration, save_cameras
    from capture.project import Project
    from capture.rig import dyadic_rig

    project = Project.create(tmp_path / "p", dyadic_rig(W, H))
    cams = make_cameras(1, ("A_left", "A_centre"))
    std = {"A_left": {"fx": 1.5, "fy": 1.6, "cx": 3.1, "cy": 0.4, "k1": 0.01}, "A_centre": {"fx": 0.5, "cx": 0.2}}
    pair = PairCalibration("A_left", "A_centre", np.eye(3), np.array([500.0, 0, 0]), baseline_std_mm=1.7,
                           rotation_std_deg=0.05)
    warning = "A_left's principal point is known to ±3.1 px: add board views near the top-left corner"
    with project.store.transaction() as f:
        save_cameras(f, cams, {"A_left-A_centre": pair}, std=std, warnings=[warning])
    info = info_section(project)
    assert info["cameras"]["A_left"]["std_px"] == {"fx": 1.5, "fy": 1.6, "cx": 3.1, "cy": 0.4}
    assert info["cameras"]["A_left"]["dist_std"] == {"k1": 0.01}
    assert info["cameras"]["A_centre"]["std_px"]["fy"] == 0.0  # not estimated (held fixed)
    assert info["pairs"]["A_left-A_centre"]["baseline_std_mm"] == 1.7
    assert info["pairs"]["A_left-A_centre"]["baseline_mm"] == 500.0
    assert info["warnings"] == [warning]
