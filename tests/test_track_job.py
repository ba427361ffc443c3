"""The tracking job over a project: annotate via the journal, build per-camera AAMs, track (serial and on a
local Dask cluster of 2 workers), results in the store, edits kept; the `headpose track` command."""

from __future__ import annotations

import json
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_aam_synth import deformation_modes, render, template68, texture  # noqa: E402

from app.jobs.base import JobContext  # noqa: E402
from capture.store import STATUS  # noqa: E402
from geometry.errors import InputError  # noqa: E402

F = 30
CAMS = ("A_left", "A_centre")
TRAIN = [0, 9, 19, 29]
REPO = Path(__file__).resolve().parents[1]


def _shapes() -> np.ndarray:
    """Smoothly moving ground-truth shapes (F, 68, 2)."""
    t, modes = template68(90), deformation_modes()
    u = np.arange(F) / F
    out = []
    for k in range(F):
        ang = 0.1 * np.sin(2 * np.pi * u[k])
        R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        s = (t + np.tensordot([np.sin(4 * u[k]), np.cos(5 * u[k])], modes, 1)) @ R.T
        out.append(s + [150 + 15 * np.sin(2 * np.pi * u[k]), 125])
    return np.array(out)


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A project with two camera videos of a rendered face, 4 annotated frames each and built AAMs."""
    from capture.media import write_video
    from capture.project import MediaRef, Project, Take
    from capture.rig import dyadic_rig
    from tracking.annotations import annotate, build_camera_model

    root = tmp_path_factory.mktemp("trackproj")
    proj = Project.create(root, dyadic_rig(width=300, height=240), name="track")
    shapes = _shapes()
    tex, base = texture(seed=1), template68(200) + 200
    frames = [cv2.cvtColor(render(tex, base, s, (240, 300)), cv2.COLOR_GRAY2BGR) for s in shapes]
    frames[14:17] = [np.zeros_like(frames[0])] * 3  # a gap with no picture
    take = Take(name="T01", frames=F)
    for cam in CAMS:
        rel = f"media/T01/{cam}.mkv"
        write_video(root / rel, iter(frames), Fraction(60000, 1001))
        take.cameras[cam] = MediaRef(path=rel)
    proj.add_take(take)
    for cam in CAMS:
        for fr in TRAIN:
            annotate(proj, "T01", cam, fr, shapes[fr], F)
    proj.checkpoint()
    for cam in CAMS:
        build_camera_model(proj, cam)
    return proj, shapes


def _check_store(proj, shapes):
    """Tracked frames are accurate, the gap is flagged, annotations are untouched."""
    for cam in CAMS:
        g = f"takes/T01/{cam}"
        st = proj.store.array(f"{g}/status")
        lm = proj.store.array(f"{g}/landmarks")
        assert (st[TRAIN] == STATUS["annotated"]).all()
        assert set(st[14:17].tolist()) <= {STATUS["failed"], STATUS["no_face"]}
        tracked = st == STATUS["tracked"]
        assert tracked.sum() >= F - len(TRAIN) - 3 - 2
        assert np.linalg.norm(lm[tracked] - shapes[tracked], axis=-1).mean() < 0.5
        assert proj.store.attrs(f"{g}/landmarks")["units"] == "px"


def test_track_serial_keeps_edits(project):
    """workers=1: every stream tracked and written; annotated frames kept."""
    from app.jobs import track

    proj, shapes = project
    out = track.run(JobContext(), proj, track.Settings.for_project(proj)).to_json()
    assert not out["errors"] and len(out["streams"]) == 2
    assert all(s["tracked"] > 0 and s["frames_per_s"] > 0 for s in out["streams"])
    _check_store(proj, shapes)


def test_track_on_local_dask_cluster(project):
    """The same job through dask.distributed (2 local worker processes) writes the same results."""
    from dask.distributed import LocalCluster

    from app.jobs import track

    proj, shapes = project
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = track.run(JobContext(), proj, track.Settings(scheduler=cluster.scheduler_address)).to_json()
    assert out["executor"] == "dask" and not out["errors"] and len(out["streams"]) == 2
    _check_store(proj, shapes)


def test_track_command_json_and_bad_camera(project):
    """`headpose track --json` prints per-stream counts; an unknown camera is a one-line error."""
    proj, _ = project
    cmd = [sys.executable, "-m", "app.cli", "track", str(proj.root), "--camera", "A_centre", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    s = out["streams"][0]
    assert s["camera"] == "A_centre" and s["tracked"] + s["annotated"] + s["failed"] + s["no_face"] == F
    r = subprocess.run(cmd[:-3] + ["--camera", "B_left"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 1 and "error" in r.stderr and "B_left" in r.stderr


def test_missing_model_is_a_clear_error(project):
    """A camera without an AAM is refused before any work starts."""
    from app.jobs.track import stream_tasks
    from tracking.annotations import model_path

    proj, _ = project
    path = model_path(proj, "A_left")
    hidden = path.with_suffix(".hidden")
    path.rename(hidden)
    try:
        with pytest.raises(InputError, match="no AAM for camera A_left"):
            stream_tasks(proj, cameras=["A_left"])
    finally:
        hidden.rename(path)


@pytest.mark.parametrize("codec, suffix", [("h264", ".mkv"), ("mjpeg", ".avi")])
def test_tracking_reader_gives_ffmpegs_grey(tmp_path, codec, suffix):
    """Grey from the luma plane equals FFmpeg's grey conversion, for studio-range (H.264) and full-range (MJPEG)
    video alike: exactly for the reader's "gray", and once mapped by its levels for tracking's "luma" reader."""
    import av

    from app.jobs.track import open_video
    from capture.media import VideoReader, luma, write_video

    rng = np.random.default_rng(3)
    frames = [cv2.GaussianBlur(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), (5, 5), 0) for _ in range(6)]
    frames[2][:] = 0  # black and white frames exercise the range ends
    frames[3][:] = 255
    path = tmp_path / f"clip{suffix}"
    write_video(path, frames, Fraction(30), codec=codec)
    with av.open(str(path)) as c:
        decoded = list(c.decode(video=0))
        assert all(luma(f) is not None for f in decoded)  # the luma-plane path, not FFmpeg's conversion
        expected = [f.to_ndarray(format="gray") for f in decoded]
    with VideoReader(path, pixel_format="gray") as r:
        grey = [r.frame(i) for i in range(len(r))]
    with open_video(path) as r:
        raw = [r.frame(i) for i in range(len(r))]
        black, white = r.grey_levels
    assert (black, white) == ((16, 235) if codec == "h264" else (0, 255))
    assert len(grey) == len(raw) == len(expected) == 6
    for g, y, e in zip(grey, raw, expected, strict=True):
        assert g.shape == y.shape == e.shape == (48, 64)
        np.testing.assert_array_equal(g, e)
        mapped = np.clip((y.astype(float) - black) * 255 / (white - black), 0, 255)
        assert np.abs(mapped - e).max() <= 0.5 + 1e-9


def test_training_frames_span_the_mouth_from_shut_to_open():
    """The demo wrangler's frames: pose extremes, near-neutral, the widest mouths and the most closed ones."""
    from app.demo.annotation import choose_training_frames

    rng = np.random.default_rng(0)
    n = 400
    pose = rng.normal(0, 3, (n, 6))
    shapes = np.tile(template68()[None].astype(float), (n, 1, 1))
    gap = np.abs(np.sin(np.arange(n) / 15.0)) * 20 + 2       # lip gap, px
    gap[[37, 140]] = 0.5                                      # two clearly shut mouths
    shapes[:, 66, 1] = shapes[:, 62, 1] + gap
    usable = np.ones(n, bool)
    frames = choose_training_frames(pose, usable, 8, shapes, 4)
    assert len(frames) == 8 + 4 + 2 and len(set(frames)) == len(frames)
    assert {37, 140} <= set(frames)                           # the closed ones
    assert sum(gap[f] > 19 for f in frames) >= 4              # the widest ones
    for axis in range(3):
        assert int(np.argmin(pose[:, axis])) in frames and int(np.argmax(pose[:, axis])) in frames
