"""One writer at a time, with real concurrent processes: the project lock (capture/lock.py), pairs of writers
that both keep their changes, GUI edits during a CLI track, and calibration workers that die with a kill -9."""

from __future__ import annotations

import os
import signal
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import make_small_project
from safety_fixture import alive, cli_process, lock_holder

from capture.project import Project


@pytest.fixture
def small(tmp_path):
    p = make_small_project(tmp_path / "p")
    p.close()
    return tmp_path / "p"


def test_a_busy_project_is_refused_naming_the_holder_and_nothing_changes(small):
    holder = lock_holder(small, 20)
    try:
        before = (small / "project.toml").read_bytes()
        cli = cli_process("import", str(small), "--take", "T02", "--camera", f"A_left={small}/media/T01/A_left.mkv",
                          env={"HEADPOSE_LOCK_WAIT_S": "0.5"})
        _, err = cli.communicate(timeout=120)
        assert cli.returncode == 1
        assert f"is being written by PID {holder.pid} (test holder)" in err and "Traceback" not in err
        assert (small / "project.toml").read_bytes() == before
    finally:
        holder.kill()
        holder.wait()


def test_a_writer_waits_for_the_lock_then_succeeds(small):
    holder = lock_holder(small, 2)
    cli = cli_process("import", str(small), "--take", "T02", "--camera", f"A_left={small}/media/T01/A_left.mkv")
    _, err = cli.communicate(timeout=120)
    holder.wait()
    assert cli.returncode == 0, err
    assert "T02" in tomllib.loads((small / "project.toml").read_text())["takes"]


def test_imports_at_once_keep_every_take(small):
    video = small / "media/T01/A_left.mkv"
    names = ("T02", "T03", "T04", "T05")  # four at once: without the lock, a take went missing most runs
    procs = [cli_process("import", str(small), "--take", take, "--camera", f"A_left={video}",
                         "--audio", f"A={small}/media/T01/A.wav", "--json") for take in names]
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0] * len(names), [r[1] for r in results]
    takes = tomllib.loads((small / "project.toml").read_text())["takes"]
    assert set(takes) == {"T01", *names}
    for t in names:
        assert sorted(takes[t]["cameras"]) == ["A_left"] and sorted(takes[t]["audio"]) == ["A"]


def _calibration_file(path: Path, names: list[str]) -> Path:
    """A rig calibration file (.toml) for cameras `names`."""
    from capture.calibration_io import write_any
    from geometry.camera import Camera

    K = np.array([[800.0, 0, 24], [0, 800, 32], [0, 0, 1]])
    cams = {n: Camera(n, K, t=np.array([100.0 * i, 0, 0]), width=48, height=64) for i, n in enumerate(names)}
    write_any(path, cams)
    return path


def test_calibrations_and_utterance_imports_at_once_keep_all(small, tmp_path):
    from capture.calibration_store import load_cameras
    from capture.textgrid import write_textgrid
    from capture.utterances import read_table

    calibs = [_calibration_file(tmp_path / f"rig{i}.toml", ["A_left", "A_centre"]) for i in range(2)]
    grids = []
    for subject, words in (("A", "hello there"), ("B", "fine thanks")):
        grids.append(tmp_path / f"{subject}.TextGrid")
        write_textgrid(grids[-1], {subject: [(0.0, 0.2, ""), (0.2, 1.0, words), (1.0, 1.4, "")]}, 1.4)
    procs = [*(cli_process("calibrate", str(small), "--import", str(c), "--json") for c in calibs),
             *(cli_process("utterances", "import", str(small), str(g), "--take", "T01", "--json") for g in grids)]
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, [r[1] for r in results]  # before: "unable to lock file"
    project = Project.open(small)
    assert sorted(load_cameras(project.store)) == ["A_centre", "A_left"]
    assert sorted(r["transcript"] for r in read_table(project.store)) == ["fine thanks", "hello there"]
    assert [p.name for p in small.iterdir() if p.name.endswith(".tmp")] == []


def test_gui_edits_during_a_cli_track_are_all_kept(tracked_tiny_demo):
    from app.jobs.tracking_session import TrackingSession
    from capture.store import STATUS

    project = tracked_tiny_demo
    take = sorted(project.config.takes)[0]
    session = TrackingSession(project, take, "A")  # the Tracking panel's API: journal first, then memory
    track = cli_process("track", str(project.root), "--camera", "A_left", "--json")
    edits, during = {}, 0
    frame = 2
    while frame < session.frames - 1 and (track.poll() is None or len(edits) < 3):
        cam = ("A_left", "A_centre")[frame % 2]
        xy = np.full((3, 2), 10.0 + frame)
        session.move_points(cam, frame, [0, 1, 2], xy)
        edits[(cam, frame)] = xy
        during += track.poll() is None
        frame += 3
        time.sleep(0.05)
    out, err = track.communicate(timeout=300)
    assert track.returncode == 0, err
    project.close()
    again = Project.open(project.root)
    for (cam, fr), xy in edits.items():
        lm = again.store.array(f"takes/{take}/{cam}/landmarks")
        st = again.store.array(f"takes/{take}/{cam}/status")
        assert np.allclose(lm[fr, :3], xy) and st[fr] == STATUS["corrected"], (cam, fr)
    assert during >= 1  # at least one edit landed while the track was running


def _children(pid: int) -> list[int]:
    """PIDs whose parent is `pid` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc and PR_SET_PDEATHSIG")
def test_kill_9_of_calibrate_leaves_no_worker_running(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur((rng.random((720, 1280, 3)) * 255).astype(np.uint8), (0, 0), 2)  # slow to search
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(tmp_path / "noise.png"), img)
    for i in range(48):
        (frames / f"f{i:03d}.png").symlink_to(tmp_path / "noise.png")
    proc = cli_process("calibrate", "--camera", f"X={frames}", "--board", "9x6", "--square", "20",
                       "--workers", "2", "--quiet")
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 90
        while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
            workers = [c for c in _children(proc.pid) if alive(c)]
            time.sleep(0.1)
        assert len(workers) >= 2, "the calibration never started its workers"
        time.sleep(0.5)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 5
        while any(alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [w for w in workers if alive(w)]
    finally:
        for w in workers:
            if alive(w):
                os.kill(w, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


def test_the_lock_is_reentrant_in_a_process_and_released_by_the_outermost_hold(small):
    from capture.lock import held, holder, project_lock

    with project_lock(small, "outer"):
        with project_lock(small, "inner"):  # a job inside a locked command: no self-deadlock
            assert held(small)
        assert held(small) and holder(small) == f"PID {os.getpid()} (outer)"
    assert not held(small)
    with project_lock(small, "again", timeout_s=0):  # released: free to take at once
        assert held(small)


def test_two_calibration_resolves_at_once_both_land(tmp_path, shared_data):
    """Two `calibrate PROJECT --resolve` together: each waits its turn and saves (once: 'unable to lock file')."""
    from capture.calibration_store import current_id
    from capture.project import MediaRef
    from capture.rig import Board, custom_rig

    stereo = shared_data / "calibration" / "opencv-stereo-left-right"
    root = tmp_path / "p"
    rig = custom_rig({"S": ["left", "right"]}, pairs=[("left", "right")], fps="30")
    p = Project.create(root, rig, name="stereo", board=Board(inner_cols=9, inner_rows=6, square_mm=30.0))
    for cam in ("left", "right"):
        folder = root / "calib" / cam
        folder.mkdir(parents=True)
        for img in sorted(stereo.glob(f"{cam}*.jpg")):
            (folder / img.name).symlink_to(img)
        p.config.calibration_media[cam] = MediaRef(path=f"calib/{cam}")
    p.save_config()
    p.close()
    first = cli_process("calibrate", str(root), "--json")
    assert first.wait(timeout=240) == 0, first.stderr.read()
    procs = [cli_process("calibrate", str(root), "--resolve", "--json") for _ in range(2)]
    for proc in procs:
        assert proc.wait(timeout=240) == 0, proc.stderr.read()
    again = Project.open(root)
    with again.store.read() as f:
        assert len(f["calibration/history"]) == 3 and current_id(again.store) == "002"
    again.close()
