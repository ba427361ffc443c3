"""Live capture with virtual (lavfi) devices: the take `record` leaves, its faults, and the scripted session.

Recordings here are 2-3 s of small frames (the 20 s acceptance run is measured by hand, docs/capture.md).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from capture.project import Project

ROOT = Path(__file__).resolve().parents[1]
CAM = "lavfi:testsrc2=size=160x120:rate=30"
MIC = "lavfi:sine=frequency=440:sample_rate=48000"


def cli(*args: str, check: bool = True, process: bool = False) -> subprocess.CompletedProcess:
    """`headpose ARGS` in this process (or, with `process`, a process of its own, as another user's would be)."""
    if process:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "HEADPOSE_LOCK_WAIT_S": "0"}
        res = subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, env=env,
                             timeout=120)
    else:
        from safety_fixture import run_cli

        rc, out, err = run_cli(list(args))
        res = subprocess.CompletedProcess(args, rc, out, err)
    if check:
        assert res.returncode == 0, res.stderr
    return res


def rig_project(root: Path) -> None:
    """A 30 fps project: subject S1 with cameras cam1 and cam2, S2 with cam3."""
    cli("new", str(root), "--fps", "30", "--subject", "S1=cam1,cam2", "--subject", "S2=cam3")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One 2 s take: cam1 all along, cam2 a source that stops after 1 s, S1's microphone."""
    root = tmp_path_factory.mktemp("rec") / "P"
    rig_project(root)
    res = cli("record", str(root), "--take", "T01", "--camera", f"cam1={CAM}",
              "--camera", "cam2=lavfi:testsrc=size=160x120:rate=30:duration=1", "--audio", f"S1={MIC}",
              "--duration", "2", "--json")
    return root, json.loads(res.stdout)


def test_record_makes_an_ordinary_take_with_exact_counts(recorded):
    root, rep = recorded
    assert rep["frames"] == 60
    assert rep["cameras"]["cam1"]["frames"] == 60 and rep["cameras"]["cam1"]["dropped"] == 0
    assert abs(rep["cameras"]["cam1"]["measured_fps"] - 30) < 0.5
    assert abs(rep["audio"]["S1"]["seconds"] - 2.0) < 1e-6
    x, rate = sf.read(root / "media" / "T01" / "S1.wav")
    spectrum = np.abs(np.fft.rfft(x[:rate]))
    assert abs(np.argmax(spectrum) - 440) <= 1   # the sine's own frequency, 1 s of it
    info = json.loads(cli("info", str(root), "--json").stdout)
    assert info["takes"]["T01"]["cameras"] == ["cam1", "cam2"] and info["takes"]["T01"]["audio"] == ["S1"]
    assert info["media_problems"] == []
    times = np.loadtxt(root / "media" / "T01" / "cam1.times.csv", delimiter=",", comments="#", skiprows=2)
    assert times.shape == (60, 3) and np.all(np.diff(times[:, 2]) > 0)   # a monotonic stamp per frame


def test_a_camera_that_stops_keeps_its_frames_and_marks_the_gap(recorded):
    root, rep = recorded
    cam2 = rep["cameras"]["cam2"]
    assert cam2["frames"] == 30 and cam2["gaps"] == [[30, 60]]
    assert any("cam2" in w for w in rep["warnings"])
    take = Project.open(root, replay=False).take("T01")
    assert take.cameras["cam2"].info["gaps"] == [[30, 60]] and take.frames == 60


def test_the_recorded_take_is_read_like_an_imported_one(recorded, tmp_path):
    root, _ = recorded
    media = root / "media" / "T01"
    cli("import", str(root), "--take", "T99", "--camera", f"cam1={media / 'cam1.mkv'}",
        "--audio", f"S1={media / 'S1.wav'}")
    p = Project.open(root, replay=False)
    rec, imp = p.take("T01").cameras["cam1"].info, p.take("T99").cameras["cam1"].info
    assert {k: rec[k] for k in ("frames", "rate", "width", "height", "hash")} == \
           {k: imp[k] for k in ("frames", "rate", "width", "height", "hash")}
    csv = tmp_path / "u.csv"
    csv.write_text("take,subject,start_s,end_s,transcript\nT01,S1,0.5,1.5,hello there\n")
    cli("utterances", "import", str(root), str(csv))
    rows = json.loads(cli("utterances", "list", str(root), "--json").stdout)["utterances"]
    assert [(r["take"], r["start_frame"], r["end_frame"]) for r in rows] == [("T01", 15, 45)]
    errs = {t: cli("track", str(root), "--take", t, "--camera", "cam1", check=False).stderr for t in ("T01", "T99")}
    assert "no AAM for camera cam1" in errs["T01"] and errs["T01"] == errs["T99"]


def test_bad_devices_and_a_second_recording_are_one_line(tmp_path):
    from capture.lock import project_lock

    root = tmp_path / "P"
    rig_project(root)
    res = cli("record", str(root), "--take", "T01", "--camera", "cam1=v4l2:/dev/video99", "--duration", "1",
              "--json", check=False)
    assert res.returncode == 1 and "v4l2:/dev/video99" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    with project_lock(root, "another recording"):
        res = cli("record", str(root), "--take", "T01", "--camera", f"cam1={CAM}", "--duration", "1", "--json",
                  check=False, process=True)
    assert res.returncode == 1 and "another recording" in res.stderr
    assert not (root / "media" / "T01").exists() or not any((root / "media" / "T01").iterdir())


def test_writers_survive_a_kill(tmp_path):
    """The sinks' files, cut off mid-write (as kill -9 leaves them), read up to their last flush."""
    from fractions import Fraction

    import av

    from capture.record.sinks import FLUSH_S, VideoSink, WavSink

    v = VideoSink(tmp_path / "a.mkv", Fraction(30), codec="h264", width=64, height=48)
    w = WavSink(tmp_path / "a.wav", 16000)
    for i in range(60):
        v.write_frame(av.VideoFrame.from_ndarray(np.full((48, 64, 3), i * 4, np.uint8), format="rgb24"), i)
        w.write(np.full(16000 // 30, i, np.int16))
        if i == 30:
            w._last -= FLUSH_S   # a header update is due, as after half a second of real time
    os.fsync(w.fh.fileno())
    copy_v, copy_w = (tmp_path / "k.mkv"), (tmp_path / "k.wav")
    copy_v.write_bytes((tmp_path / "a.mkv").read_bytes())   # the files as they are now, never closed
    copy_w.write_bytes((tmp_path / "a.wav").read_bytes())
    with av.open(str(copy_v)) as c:
        n = sum(1 for _ in c.decode(video=0))
    assert n >= 30
    x, rate = sf.read(copy_w, dtype="int16")
    assert len(x) >= 31 * (16000 // 30) and x[-1] >= 30


@pytest.mark.parametrize("suffix", [".csv", ".toml"])
def test_scripts_read_and_refuse(tmp_path, suffix):
    from capture.record.script import read_script
    from geometry.errors import InputError

    p = tmp_path / f"s{suffix}"
    if suffix == ".csv":
        p.write_text("vignette,speaker,text,style\nV1,S1,Hello,neutral\nV1,S2,Hi,\n")
        assert [(x.speaker, x.text, x.style) for x in read_script(p, ["S1", "S2"])] == \
               [("S1", "Hello", "neutral"), ("S2", "Hi", "")]
    else:
        p.write_text('[[line]]\nvignette="V1"\nspeaker="S1"\ntext="Hello"\nstyles=["a","b","c"]\n')
        assert [x.style for x in read_script(p, ["S1"])] == ["a", "b", "c"]
    with pytest.raises(InputError, match="not a rig subject"):
        read_script(p, ["Z"])


def test_a_full_disk_stops_the_take_cleanly(tmp_path):
    """A file-size limit (EFBIG, as ENOSPC) mid-take: the stream stops, the take ends, every file is valid."""

    import av

    root = tmp_path / "P"
    rig_project(root)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    # the limit is set by the child itself: a preexec_fn can deadlock a forked child of this threaded process
    limited = ("import resource, runpy, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000)); "
               "sys.argv[0] = 'headpose'; runpy.run_module('app.cli', run_name='__main__')")
    res = subprocess.run([sys.executable, "-c", limited, "record", str(root), "--take", "T01", "--camera",
                          f"cam1={CAM}", "--audio", f"S1={MIC}", "--codec", "rawvideo", "--duration", "3", "--json"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    assert any("disk full" in w for w in rep["warnings"])
    n = rep["cameras"]["cam1"]["frames"]
    assert 3 <= n < 90 and rep["frames"] < 90          # stopped early, with the frames that fit
    with av.open(str(root / "media" / "T01" / "cam1.mkv")) as c:
        assert sum(1 for _ in c.decode(video=0)) == n
    assert abs(rep["audio"]["S1"]["seconds"] - rep["frames"] / 30) < 0.05



def test_a_session_without_devices_logs_timecode_and_cuts_the_imported_take(tmp_path):
    """External recorders: prompt times by the wall clock's timecode; a take imported later with a start
    timecode gets the lines read as utterances (a skipped line gives none)."""
    import time

    from app.jobs.session import SessionRun, Settings, rows_from_timecode_log
    from capture.project import MediaRef, Take
    from capture.record.script import read_log
    from capture.timecode import from_frames

    root = tmp_path / "P"
    rig_project(root)
    script = tmp_path / "s.csv"
    script.write_text("vignette,speaker,text,style\nV1,S1,One,\nV1,S2,Two,\nV2,S1,Three,\n")
    project = Project.open(root)
    sess = SessionRun(project, Settings.for_project(project, script=str(script), take="T05", no_devices=True))
    sess.start()
    for act in ("next", "skip", "next"):
        time.sleep(0.1)
        getattr(sess.prompter, act)()
    res = sess.finish()
    assert (res.lines_read, res.lines_skipped, res.utterances) == (2, 1, 0)
    events = read_log(root / res.log)
    assert all(e["timecode"].count(":") == 3 for e in events)
    start_tc = from_frames(int(round((events[0]["tc_s"] - 2.0) * 30)), project.config.rig.frame_rate,
                           drop_frame=False)            # the recorders started 2 s before the first line
    project.add_take(Take("T05", cameras={"cam1": MediaRef("media/x.mkv", start_timecode=start_tc)}, frames=900))
    rows = rows_from_timecode_log(project, root / res.log, "T05")
    assert [(r["subject"], r["transcript"]) for r in rows] == [("S1", "One"), ("S1", "Three")]
    assert abs(rows[0]["start_s"] - 2.0) <= 1 / 30 + 1e-9
    assert abs((rows[0]["end_s"] - rows[0]["start_s"]) - (events[1]["t_s"] - events[0]["t_s"])) < 0.01


def test_compressed_device_frames_are_stored_as_they_come(tmp_path):
    """An MJPEG source (a file played as a device) is written without re-encoding: the same packets."""
    import av

    src = tmp_path / "mjpeg.mkv"
    with av.open(str(src), "w") as out:
        st = out.add_stream("mjpeg", rate=30)
        st.width, st.height, st.pix_fmt = 64, 48, "yuvj420p"
        for i in range(45):
            img = np.full((48, 64, 3), (i * 5) % 255, np.uint8)
            for pkt in st.encode(av.VideoFrame.from_ndarray(img, format="rgb24").reformat(format="yuvj420p")):
                out.mux(pkt)
        for pkt in st.encode(None):
            out.mux(pkt)
    root = tmp_path / "P"
    rig_project(root)
    rep = json.loads(cli("record", str(root), "--take", "T01", "--camera", f"cam1=file:{src}", "--duration", "1",
                         "--json").stdout)
    assert rep["cameras"]["cam1"]["codec"] == "passthrough" and rep["cameras"]["cam1"]["frames"] == 30

    def packets(path: Path) -> list[bytes]:
        with av.open(str(path)) as c:
            return [bytes(p) for p in c.demux(video=0) if p.size]

    assert packets(root / "media" / "T01" / "cam1.mkv") == packets(src)[:30]


def test_kill_9_mid_take_leaves_playable_files_and_recover_makes_the_take(tmp_path):
    """kill -9 of the command and every capture process 2.5 s into a take: each file reads to >= 1.5 s."""
    import signal
    import time

    import av

    root = tmp_path / "P"
    rig_project(root)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "record", str(root), "--take", "T01", "--camera",
                             f"cam1={CAM}", "--audio", f"S1={MIC}", "--duration", "20", "--json"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    manifest = root / "media" / "T01" / "recording.json"
    deadline = time.monotonic() + 60
    while not manifest.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(2.8)                          # the take starts 0.3 s after the manifest
    os.killpg(proc.pid, signal.SIGKILL)      # the command and its capture processes, as a crash takes them
    proc.wait()
    with av.open(str(root / "media" / "T01" / "cam1.mkv")) as c:
        assert sum(1 for _ in c.decode(video=0)) >= 45
    assert sf.info(str(root / "media" / "T01" / "S1.wav")).duration >= 1.5
    info = json.loads(cli("info", str(root), "--json").stdout)
    assert info["takes"] == {}               # the project opens; nothing half-written was registered
    rep = json.loads(cli("record", str(root), "--take", "T01", "--recover", "--json").stdout)
    assert rep["cameras"]["cam1"]["frames"] >= 45 and rep["audio"]["S1"]["seconds"] >= 1.5


def test_ltc_decodes_and_drives_a_session_without_devices(tmp_path):
    """LTC made for 10:00:00:00 onwards, noisy and cut mid-word, decodes frame-exact; played as a device it
    is the timecode a no-device session logs."""
    import time
    from fractions import Fraction

    from app.jobs.session import SessionRun, Settings
    from capture.record.ltc import decode, encode
    from capture.record.script import read_log
    from capture.timecode import from_frames

    tcs = [from_frames(36000 * 30 + i, Fraction(30), drop_frame=False) for i in range(150)]
    x = encode(tcs, 30, 48000) + np.random.default_rng(1).normal(0, 0.05, 150 * 1600)
    words = decode(x[1234:], 30, 48000)
    assert [(s + 1234, t) for s, t in words] == [(k * 1600, tcs[k]) for k in range(1, 149)]
    sf.write(tmp_path / "ltc.wav", (x * 20000).astype(np.int16), 48000)
    root = tmp_path / "P"
    rig_project(root)
    script = tmp_path / "s.csv"
    script.write_text("vignette,speaker,text,style\nV1,S1,One,\nV1,S2,Two,\n")
    project = Project.open(root)
    sess = SessionRun(project, Settings.for_project(project, script=str(script), take="T05", no_devices=True,
                                                    ltc=f"file:{tmp_path / 'ltc.wav'}"))
    sess.start()
    for _ in range(2):
        time.sleep(0.4)
        sess.prompter.next()
    res = sess.finish()
    ev = read_log(root / res.log)
    assert 36000.0 <= ev[0]["tc_s"] < 36003.0 and ev[0]["timecode"].startswith("10:00:0")
    for a, b in zip(ev, ev[1:]):             # the timecode runs with the capture clock, within two frames
        assert abs((b["tc_s"] - a["tc_s"]) - (b["t_s"] - a["t_s"])) <= 2 / 30


def test_a_clap_checks_the_sync(tmp_path):
    """A flash on camera and a click on the microphone at 1 s: both found, on the take clock, within a frame."""
    root = tmp_path / "P"
    rig_project(root)
    flash = "lavfi:color=c=black:s=160x120:r=30,drawbox=w=160:h=120:c=white:t=fill:enable='between(t,1,1.1)'"
    click = "lavfi:aevalsrc=exprs='0.9*between(t,1,1.003)':s=48000"
    rep = json.loads(cli("record", str(root), "--take", "T01", "--camera", f"cam1={flash}", "--camera",
                         f"cam2={CAM}", "--audio", f"S1={click}", "--duration", "2", "--json").stdout)
    cam, mic = rep["cameras"]["cam1"]["sync"], rep["audio"]["S1"]["sync"]
    assert abs(mic["clap_s"] - 1.0) < 0.006 and abs(cam["clap_s"] - 1.0) < 1e-6
    assert abs(cam["clap_residual_ms"]) < 1000 / 30 and mic["clap_residual_ms"] == 0.0
    assert "clap_s" not in rep["cameras"]["cam2"]["sync"]        # a moving test pattern is no clap
