"""bench/scale.py's builder: a tiny synthetic project (0.01 h) that opens, is shaped like tracking output
and whose landmarks triangulate back to the rigid face they were projected from."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.append(str(REPO / "bench"))  # after the repo: bench/capture.py must not shadow the package in a spawned child

import scale  # noqa: E402

from capture.calibration_store import load_cameras  # noqa: E402
from capture.project import Project  # noqa: E402
from capture.utterances import read_table  # noqa: E402
from geometry.triangulate import triangulate  # noqa: E402


def test_builder_makes_an_openable_project_of_the_requested_size(tmp_path):
    size = scale.build(tmp_path / "p", 0.01, 6)
    p = Project.open(tmp_path / "p")
    frames = int(round(0.01 * 3600 * float(p.config.rig.frame_rate)))
    assert size == {"takes": 1, "stream_frames": 6 * frames, "utterances": len(read_table(p.store))}
    take = next(iter(p.config.takes))
    assert p.store.keys(f"/takes/{take}") == sorted(p.config.rig.camera_names() + ["A", "B", "audio"])
    lm = p.store.array(f"/takes/{take}/A_left/landmarks")
    assert lm.dtype == np.float32 and lm.shape == (frames, 68, 2)
    assert p.store.array(f"/takes/{take}/A_left/status").dtype == np.uint8
    assert len(p.store.array(f"/takes/{take}/audio/B")) == int(frames / float(p.config.rig.frame_rate) * 16000)
    cams = load_cameras(p.store)
    names = p.config.rig.camera_names("A")
    uv = np.stack([p.store.array(f"/takes/{take}/{c}/landmarks")[:5] for c in names]).astype(float)
    pts = triangulate([cams[c] for c in names], uv).points_mm
    face = scale.face_mm()

    def dists(x):
        return np.linalg.norm(x[..., :, None, :] - x[..., None, :, :], axis=-1)

    assert np.abs(dists(pts) - dists(face)).max() < 3.0  # the same rigid face, to within the 0.3 px noise


def test_results_of_separate_runs_are_merged_per_operation(tmp_path):
    path = tmp_path / "results.json"
    scale.merge_saved(path, {0.1: {"ops": {"info": {"seconds": 1.0, "peak_rss_mb": 90.0}}, "disk_gb": 0.2,
                                   "build_s": 5.0}})
    merged = scale.merge_saved(path, {0.1: {"ops": {"gui": {"seconds": 2.0, "peak_rss_mb": 300.0}},
                                            "disk_gb": 0.3, "build_s": float("nan")},
                                      6.0: {"ops": {"gui": {"seconds": 3.0, "peak_rss_mb": 310.0}}}})
    assert merged[0.1]["ops"] == {"info": {"seconds": 1.0, "peak_rss_mb": 90.0},
                                  "gui": {"seconds": 2.0, "peak_rss_mb": 300.0}}
    assert merged[0.1]["disk_gb"] == 0.3 and merged[0.1]["build_s"] == 5.0  # not measured (NaN) keeps the old
    assert scale.slope([0.1, 6.0], [2.0, 3.0]) == pytest.approx(np.log(1.5) / np.log(60.0), rel=1e-12)
