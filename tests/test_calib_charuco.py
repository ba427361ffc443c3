"""ChArUco boards: synthetic ChArUco footage of a pair of the demo rig's cameras (demo resolution)
calibrates against the true cameras as well as the chequerboard on the same board path, partial views
entering the solves by their point ids, errors within the reported uncertainty."""

from __future__ import annotations

import re

import numpy as np
import pytest

from app.demo.scoring.calibration import score_cameras
from capture.rig import Board, dyadic_rig
from capture.synthetic import calibration_footage as cf
from capture.synthetic.rig import SIZES, make_cameras, seats
from geometry.board import paint_markers

pytestmark = pytest.mark.slow  # renders 2 x 80 frames at demo resolution (~45 s on 2 cores)

BOARD = Board()
FRAMES = 40
PAIRS = [("A_left", "A_centre")]
FACTOR = 1.5  # ChArUco's error may be this many times the chequerboard's, or within its reported 1 σ


@pytest.fixture(scope="module")
def trials():
    """The demo rig (subject A, demo resolution), one board path through its left and centre views, and
    the solutions from the chequerboard and from the ChArUco board on the same squares."""
    rig = dyadic_rig(SIZES["demo"].width, SIZES["demo"].height, ("A",))
    rng = np.random.default_rng(3)
    cams = make_cameras(rig, SIZES["demo"], rng)
    cams = {n: cams[n] for n in ("A_left", "A_centre")}
    R, t = cf.rig_trajectory(rng, FRAMES, 8, *seats(rig)["A"], BOARD, list(cams.values()))
    cb = cf.board_trial(cams, cf.detect_footage(cams, R, t, BOARD), BOARD, PAIRS)
    ch = cf.board_trial(cams, cf.detect_footage(cams, R, t, BOARD, charuco=cf.charuco_of(BOARD)), BOARD, PAIRS)
    return cams, cb, ch


def test_charuco_footage_calibrates_the_demo_rig(trials):
    cams, _, ch = trials
    score = score_cameras(cams, ch.solution)
    assert ch.partial_views > 0  # views showing part of the board entered the solves
    assert np.median(ch.corner_err_px) < 0.08 and ch.corner_err_px.max() < 0.7, ch.corner_err_px.max()
    assert score["fx_rel_err_max"] < 0.002 and score["rotation_err_deg_max"] < 0.2, score
    assert score["cxcy_z_max"] < 3 and score["baseline_z_max"] < 3, score  # errors within the reported σ
    assert score["rms_px_max"] < 0.12, score


def test_charuco_calibrates_as_well_as_the_chequerboard(trials):
    """Same rig, same board path and frames: corners and RMS within 1.2x the chequerboard's; intrinsics,
    baseline and rotation errors within FACTOR x the chequerboard's or within its reported σ (on this
    footage the σ are ~5x the chequerboard's actual errors, so noise dominates). Before the markers were
    painted out for refinement: corners 2.2x, RMS 3.4x, fx 0.25 % and baseline 3.4 mm against the
    chequerboard's σ 0.10 % and 1.2 mm."""
    cams, cb, ch = trials
    s_cb, s_ch = score_cameras(cams, cb.solution), score_cameras(cams, ch.solution)
    assert np.median(ch.corner_err_px) < 1.2 * np.median(cb.corner_err_px)
    assert s_ch["rms_px_max"] < 1.2 * s_cb["rms_px_max"], (s_ch, s_cb)
    sol = cb.solution
    pair = next(iter(sol.pairs.values()))
    sd = {"fx_rel_err_max": max(sol.std[n]["fx"] / sol.cameras[n].K[0, 0] for n in sol.cameras),
          "cxcy_err_px_max": max(sol.std[n][k] for n in sol.cameras for k in ("cx", "cy")),
          "baseline_err_mm_max": pair.baseline_std_mm, "rotation_err_deg_max": pair.rotation_std_deg}
    for key, sigma in sd.items():
        assert s_ch[key] <= max(FACTOR * s_cb[key], sigma), (key, s_ch[key], s_cb[key], sigma)


def test_charuco_warnings_name_its_poorly_pinned_parameters(trials):
    """The uncertainty warnings work for ChArUco solutions: each quotes the solution's own σ."""
    _, _, ch = trials
    sol = ch.solution
    assert sol.warnings
    for w in sol.warnings:
        sigma = float(re.search(r"±([0-9.]+)", w).group(1))
        cam = w.split("'")[0]
        if cam in sol.std:
            assert sigma == pytest.approx(max(sol.std[cam]["cx"], sol.std[cam]["cy"]), abs=0.05) and sigma > 1
        else:
            assert sigma == pytest.approx(next(iter(sol.pairs.values())).baseline_std_mm, abs=0.05)


def test_painting_out_markers_leaves_the_chequerboard():
    """A marker painted out takes its paper's grey; the black squares beside it are untouched."""
    img = np.full((40, 60), 230, np.uint8)
    img[:, :20] = 20  # a black square on the left
    img[12:28, 32:48] = 20  # a marker in the white square on the right
    img[16:24, 36:44] = 230  # with a white bit
    quad = np.array([[[31.5, 11.5], [47.5, 11.5], [47.5, 27.5], [31.5, 27.5]]], np.float32)
    out = paint_markers(img, quad)
    assert (out[:, 21:] == 230).all() and (out[:, :20] == 20).all()
