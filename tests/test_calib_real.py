"""The standalone `headpose calibrate` on OpenCV's real stereo set (skipped without ../shared/data), and
the errors a user gets for a wrong board size, unrelated images and a single usable view."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from capture.calibration_io import read_any, read_yaml

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "calibration" / "opencv-stereo-left-right"


@pytest.fixture(scope="module")
def stereo_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip("../shared/data/calibration/opencv-stereo-left-right is not present")
    return DATA


@pytest.fixture(scope="module")
def stereo_run(stereo_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("calib") / "rig.toml"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["calibrate", "--camera", f"left={stereo_dir}/left*.jpg", "--camera",
                   f"right={stereo_dir}/right*.jpg", "--board", "9x6", "--square", "30", "--pairs", "left-right",
                   "--out", str(out), "--json", "--quiet", "--workers", "2"])
    return rc, json.loads(buf.getvalue()), out


def test_left_camera_matches_opencv_stored_calibration(stereo_run, stereo_dir):
    rc, res, _ = stereo_run
    assert rc == 0
    ref = read_yaml(stereo_dir / "left_intrinsics.yml")
    left = res["cameras"]["left"]
    assert abs(left["fx"] / ref.K[0, 0] - 1) < 0.01
    assert abs(left["fy"] / ref.K[1, 1] - 1) < 0.01
    assert abs(left["cx"] / ref.K[0, 2] - 1) < 0.01
    assert abs(left["cy"] / ref.K[1, 2] - 1) < 0.01
    assert left["rms"] < 0.5 and res["cameras"]["right"]["rms"] < 0.5
    assert left["views_used"] == 13


def test_stereo_baseline_and_json_shape(stereo_run):
    _, res, _ = stereo_run
    pair = res["pairs"]["left-right"]
    assert set(pair) == {"R", "T", "rms", "baseline_std_mm", "rotation_std_deg"} and len(pair["R"]) == 3
    assert 0 < pair["baseline_std_mm"] < 1.5 and 0 < pair["rotation_std_deg"] < 0.5
    assert abs(np.linalg.norm(pair["T"]) - 100.0) < 1.5  # Bouguet's published T = [-99.80, 1.12, 0.05] mm
    assert pair["rms"] < 0.5
    cam = res["cameras"]["right"]
    assert set(cam) == {"fx", "fy", "cx", "cy", "dist", "rms", "views_used", "views_rejected", "std_px", "dist_std"}
    assert all(0 < cam["std_px"][k] < 3 for k in ("fx", "fy", "cx", "cy"))
    assert len(cam["dist"]) == 5


def test_exported_toml_reads_back(stereo_run):
    _, res, out = stereo_run
    cams = read_any(out)
    assert set(cams) == {"left", "right"}
    assert cams["left"].K[0, 0] == pytest.approx(res["cameras"]["left"]["fx"])
    from geometry.rotations import rodrigues_to_matrix

    assert np.allclose(cams["left"].R, np.eye(3))  # left is the rig's world frame
    assert np.allclose(rodrigues_to_matrix(np.array(res["pairs"]["left-right"]["R"])), cams["right"].R, atol=1e-9)
    assert np.linalg.norm(cams["right"].t) == pytest.approx(np.linalg.norm(res["pairs"]["left-right"]["T"]))


def _cli(args, capsys) -> tuple[int, str]:
    rc = main(["calibrate", *args, "--quiet", "--workers", "1"])
    return rc, capsys.readouterr().err


def test_wrong_board_size_is_a_clear_error(stereo_dir, tmp_path, capsys):
    for i in (1, 2, 3):
        shutil.copy(stereo_dir / f"left0{i}.jpg", tmp_path)
    rc, err = _cli(["--camera", f"left={tmp_path}", "--board", "9x5", "--square", "30"], capsys)
    assert rc == 1
    assert "never found" in err and "9x5" in err and "try --board 9x6" in err


def test_unrelated_images_are_a_clear_error(tmp_path, capsys):
    rng = np.random.default_rng(0)
    for i in range(3):
        img = cv2.GaussianBlur(rng.integers(0, 255, (120, 160), dtype=np.uint8), (0, 0), 3)
        cv2.imwrite(str(tmp_path / f"img{i}.png"), img)
    rc, err = _cli(["--camera", f"cam={tmp_path}/*.png", "--board", "9x6", "--square", "30"], capsys)
    assert rc == 1
    assert "never found" in err and "inner-corner count is the usual cause" in err


def test_single_usable_view_is_a_clear_error(stereo_dir, capsys):
    rc, err = _cli(["--camera", f"left={stereo_dir}/left01.jpg", "--board", "9x6", "--square", "30"], capsys)
    assert rc == 1
    assert "too few usable board views" in err
