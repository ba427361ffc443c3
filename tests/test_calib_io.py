"""Calibration persistence: store.h5 round trip with history and per-view records, OpenCV YAML and
aniposelib TOML round trips, reading OpenCV's own YAML, malformed files refused with InputError."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_calib_fixtures import make_cameras

from capture.calibration_io import read_any, read_toml, read_yaml, write_any
from capture.calibration_store import (
    PairCalibration,
    ViewRecord,
    calibration_ids,
    current_id,
    load_cameras,
    load_pairs,
    load_views,
    save_cameras,
)
from capture.store import Store
from geometry.calibrate import pair_from_cameras
from geometry.errors import InputError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "calibration" / "opencv-stereo-left-right"


def _assert_same(a, b):
    np.testing.assert_allclose(a.K, b.K)
    np.testing.assert_allclose(a.dist, b.dist)
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    np.testing.assert_allclose(a.t, b.t)
    assert (a.width, a.height) == (b.width, b.height)


def test_store_round_trip_keeps_history(tmp_path):
    store = Store.create(tmp_path / "store.h5")
    with pytest.raises(InputError, match="no calibration"):
        load_cameras(store)
    cams = make_cameras(0)
    R, T = pair_from_cameras(cams["L"], cams["C"])
    pairs = {"L-C": PairCalibration("L", "C", R, T, np.eye(3), np.eye(3), 0.12)}
    views = {"L": ViewRecord(["frame 0", "frame 1"], np.zeros((2, 45, 2)), np.array([True, False]),
                             ["", "blurred"], np.array([0.1, np.nan]), np.array([1.7, 6.0]), np.array([0, 1]),
                             ["", "blurred"])}
    with store.transaction() as f:
        first = save_cameras(f, cams, pairs, rms_px={"L": 0.1}, views_used={"L": 1}, views=views)
    moved = {n: c for n, c in make_cameras(1).items()}
    with store.transaction() as f:
        second = save_cameras(f, moved)
    assert calibration_ids(store) == [first, second] and current_id(store) == second
    for n in cams:
        _assert_same(load_cameras(store)[n], moved[n])
        _assert_same(load_cameras(store, first)[n], cams[n])
    p = load_pairs(store, first)["L-C"]
    np.testing.assert_allclose(p.T, T)
    assert load_pairs(store) == {}
    v = load_views(store, "L", first)
    assert v.reasons == ["", "blurred"] and v.names == ["frame 0", "frame 1"] and v.used.tolist() == [True, False]


def test_yaml_and_toml_round_trip(tmp_path):
    cams = make_cameras(2)
    write_any(tmp_path / "rig.toml", cams)
    back = read_toml(tmp_path / "rig.toml")
    assert list(back) == list(cams)
    for n in cams:
        _assert_same(back[n], cams[n])
    paths = write_any(tmp_path / "cam.yaml", cams)
    assert [p.name for p in paths] == ["cam-L.yaml", "cam-C.yaml", "cam-R.yaml"]
    for n, p in zip(cams, paths):
        _assert_same(read_yaml(p), cams[n])
        assert read_yaml(p).name == n


def test_reads_opencv_sample_yaml():
    if not DATA.is_dir():
        pytest.skip("../shared/data is not present")
    cam = read_yaml(DATA / "left_intrinsics.yml")
    assert cam.K[0, 0] == pytest.approx(535.9157, abs=1e-3)
    assert cam.dist[4] == pytest.approx(0.238392, abs=1e-5)
    assert (cam.width, cam.height) == (640, 480)


def test_malformed_files_are_input_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[cam_0\nname=")
    with pytest.raises(InputError, match="does not parse"):
        read_any(bad)
    empty = tmp_path / "empty.toml"
    empty.write_text("[metadata]\nerror = 0.1\n")
    with pytest.raises(InputError, match=r"no \[cam_N\]"):
        read_any(empty)
    junk = tmp_path / "junk.yaml"
    junk.write_text("%YAML:1.0\n---\nfoo: 1\n")
    with pytest.raises(InputError, match="camera_matrix"):
        read_any(junk)
    with pytest.raises(InputError, match="unknown calibration file type"):
        write_any(tmp_path / "x.json", make_cameras(0))
