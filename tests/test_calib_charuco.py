"""ChArUco boards: synthetic ChArUco footage of a pair of the demo rig's cameras (demo resolution)
calibrates against the true cameras, partial views entering the solves by their point ids, errors within
the reported uncertainty."""

from __future__ import annotations

import numpy as np
import pytest

from app.demo.scoring.calibration import score_cameras
from capture.rig import Board, dyadic_rig
from capture.synthetic import calibration_footage as cf
from capture.synthetic.rig import SIZES, make_cameras, seats
from geometry.board import board_points, detect, detect_charuco
from geometry.calibrate import CalibOptions, solve_rig

pytestmark = pytest.mark.slow  # renders 80 frames at demo resolution (~30 s on 2 cores)

BOARD = Board()
FRAMES = 40


@pytest.fixture(scope="module")
def footage():
    """The demo rig (subject A, demo resolution) and a board path through its three views."""
    rig = dyadic_rig(SIZES["demo"].width, SIZES["demo"].height, ("A",))
    rng = np.random.default_rng(3)
    cams = make_cameras(rig, SIZES["demo"], rng)
    cams = {n: cams[n] for n in ("A_left", "A_centre")}  # one pair keeps the test small
    R, t = cf.rig_trajectory(rng, FRAMES, 8, *seats(rig)["A"], BOARD, list(cams.values()))
    return cams, R, t, [("A_left", "A_centre")]


def _solve(cams, R, t, pairs, charuco):
    """Render, detect and solve one board type; also the detections' corner errors against the truth."""
    rng = np.random.default_rng(0)
    corners, reasons, ids, errs = {}, {}, {}, []
    obj = board_points(BOARD.inner_cols, BOARD.inner_rows, BOARD.square_mm)
    for n, cam in cams.items():
        frames = cf.board_frames(cam, BOARD, R, t, rng, charuco=charuco)
        dets = [detect_charuco(im, charuco) if charuco else detect(im, BOARD.inner_cols, BOARD.inner_rows)
                for im in frames]
        corners[n] = [d.corners for d in dets]
        reasons[n] = [d.reason for d in dets]
        ids[n] = [d.ids for d in dets]
        for d, Rk, tk in zip(dets, R, t):
            if d.usable:
                truth = cam.project(obj @ Rk.T + tk)
                errs.append(np.abs(d.corners - (truth if d.ids is None else truth[d.ids])).max())
    sol = solve_rig(corners, reasons, {n: (c.width, c.height) for n, c in cams.items()}, BOARD.inner_cols,
                    BOARD.inner_rows, BOARD.square_mm, [tuple(p) for p in pairs],
                    options=CalibOptions(dist_terms=1), max_views=40, ids=ids if charuco else None)
    partial = sum(d is not None and len(d) < len(obj) for v in ids.values() for d in v)
    return sol, score_cameras(cams, sol), partial, np.median(errs)


def test_charuco_footage_calibrates_the_demo_rig(footage):
    cams, R, t, pairs = footage
    sol, score, partial, corner_err = _solve(cams, R, t, pairs, cf.charuco_of(BOARD))
    assert partial > 0  # views showing part of the board entered the solves
    assert corner_err < 0.5, corner_err
    # the chequerboard on this footage: fx 0.02 %, cx/cy 2.0 px, baseline 0.03 mm, rotation 0.08 deg
    assert score["fx_rel_err_max"] < 0.005 and score["rotation_err_deg_max"] < 0.3, score
    assert score["cxcy_z_max"] < 3 and score["baseline_z_max"] < 3, score  # errors within the reported σ
    assert score["rms_px_max"] < 0.5, score
