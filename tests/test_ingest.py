"""Ingest of a small shoot built from scratch: timecode offsets exact, audio offset within 1 ms, relink."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from capture.ingest import check_media, import_take
from capture.media import VideoReader, write_video, write_wav
from capture.project import Project
from capture.rig import dyadic_rig
from geometry.errors import InputError

REPO = Path(__file__).resolve().parents[1]
RATE = Fraction(60000, 1001)
SR = 44100


def clock_frame(global_index: int, h: int = 96, w: int = 64) -> np.ndarray:
    """A frame with a burnt-in counter of the global clock (text, and the value coded in a pixel block)."""
    img = np.full((h, w, 3), 40, np.uint8)
    cv2.putText(img, str(global_index), (2, h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
    img[-16:, :16] = 8 * (global_index % 32) + 4    # coarse levels survive lossy coding
    img[-16:, 16:32] = 8 * (global_index // 32) + 4
    return img


def read_counter(img: np.ndarray) -> int:
    lo, hi = img[-12:-4, 4:12].mean(), img[-12:-4, 20:28].mean()
    return int(round((lo - 4) / 8)) + 32 * int(round((hi - 4) / 8))


def speechy(n: int, rng) -> np.ndarray:
    """Bursty band-limited noise: a correlation target with one clear peak."""
    x = rng.normal(size=n) * np.repeat(rng.random(n // 2205 + 1) > 0.5, 2205)[:n]
    return (0.3 * np.convolve(x, np.ones(4) / 4, mode="same")).astype(np.float32)


@pytest.fixture
def shoot(tmp_path):
    """Camera A: H.264 .mov from 01:00:00;00 with scratch audio; camera B: FFV1 .mkv from 01:00:00;30;
    lavalier WAV at 44.1 kHz starting 0.4321 s after camera A."""
    rng = np.random.default_rng(7)
    n_frames = 240
    duration = n_frames / float(RATE)
    room = speechy(int(SR * (duration + 1)), rng)  # what the room heard, from camera A's start
    d = tmp_path / "shoot"
    write_video(d / "A_centre.mov", (clock_frame(i) for i in range(n_frames)), RATE, codec="h264",
                start_timecode="01:00:00;00", audio=(room[: int(SR * duration)], SR))
    write_video(d / "A_left.mkv", (clock_frame(i + 30) for i in range(n_frames - 30)), RATE, codec="ffv1",
                start_timecode="01:00:00;30")
    lag = 0.4321
    lav = room[int(round(lag * SR)):] * 0.8 + rng.normal(scale=0.002, size=len(room) - int(round(lag * SR)))
    write_wav(d / "A.wav", lav, SR)
    return d, lag


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_import_finds_offsets_exactly_and_audio_within_1ms(tmp_path, shoot):
    d, lag = shoot
    project = Project.create(tmp_path / "p", dyadic_rig())
    rep = import_take(project, "T01", {"A_centre": str(d / "A_centre.mov"), "A_left": str(d / "A_left.mkv")},
                      {"A": str(d / "A.wav")})
    assert rep.video_offsets == {"A_centre": 0, "A_left": 30}
    assert abs(rep.audio_offsets_s["A"] - lag) < 1e-3
    assert rep.audio_confidence["A"] > 0.5
    take = Project.open(tmp_path / "p").take("T01")
    assert take.frames == 240
    assert take.cameras["A_left"].info["hash"] and take.cameras["A_left"].info["frames"] == 210
    assert take.audio["A"].info["resampled_from"] == 44100
    # on the take's clock both cameras show the same burnt-in counter
    ra, rb = VideoReader(d / "A_centre.mov"), VideoReader(d / "A_left.mkv")
    for k in (30, 77, 200):
        assert read_counter(rb.frame(k - take.cameras["A_left"].offset_frames)) == k
        assert read_counter(ra.frame(k)) == k


def test_seeking_200_random_frames_of_imported_h264(tmp_path, shoot):
    d, _ = shoot
    project = Project.create(tmp_path / "p", dyadic_rig())
    import_take(project, "T01", {"A_centre": str(d / "A_centre.mov")})
    path = project.resolve(project.take("T01").cameras["A_centre"].path)
    sequential = [f.copy() for f in VideoReader(path)]
    reader = VideoReader(path)
    for i in np.random.default_rng(3).integers(0, len(sequential), 200):
        assert np.array_equal(reader.frame(int(i)), sequential[int(i)])


def test_moved_file_gives_relink_message_and_relink_restores(tmp_path, shoot):
    d, _ = shoot
    project = Project.create(tmp_path / "p", dyadic_rig())
    import_take(project, "T01", {"A_centre": str(d / "A_centre.mov"), "A_left": str(d / "A_left.mkv")})
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    shutil.move(d / "A_left.mkv", moved / "A_left.mkv")
    r = subprocess.run([sys.executable, "-m", "app.cli", "info", str(tmp_path / "p")], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert "missing media" in r.stderr and "headpose relink" in r.stderr
    problems = check_media(Project.open(tmp_path / "p"))
    assert [p["camera"] for p in problems] == ["A_left"]
    r = subprocess.run([sys.executable, "-m", "app.cli", "relink", str(tmp_path / "p"), "--search", str(moved),
                        "--json"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["problems"] == []
    assert check_media(Project.open(tmp_path / "p")) == []


def test_changed_file_is_detected_and_not_relinked_silently(tmp_path, shoot):
    d, _ = shoot
    project = Project.create(tmp_path / "p", dyadic_rig())
    import_take(project, "T01", {"A_left": str(d / "A_left.mkv")})
    write_video(d / "A_left.mkv", (clock_frame(i) for i in range(50)), RATE, codec="ffv1")
    problems = check_media(Project.open(tmp_path / "p"))
    assert problems and problems[0]["problem"] == "changed"


def _vfr_file(path: Path) -> None:
    """A video whose frame timestamps are irregular (variable frame rate)."""
    with av.open(str(path), "w") as out:
        s = out.add_stream("ffv1", rate=30)
        s.width, s.height, s.pix_fmt = 32, 32, "bgr0"
        s.codec_context.time_base = Fraction(1, 1000)
        t = 0
        for i in range(20):
            fr = av.VideoFrame.from_ndarray(np.full((32, 32, 3), i, np.uint8), format="bgr24")
            fr.pts, fr.time_base = t, Fraction(1, 1000)
            t += 16 if i % 2 else 50
            for pkt in s.encode(fr):
                out.mux(pkt)
        for pkt in s.encode():
            out.mux(pkt)


@pytest.mark.parametrize("case", ["garbage", "no_video", "stereo_wav", "vfr", "unknown_camera", "truncated"])
def test_bad_input_is_refused_and_project_unchanged(tmp_path, shoot, case):
    d, _ = shoot
    project = Project.create(tmp_path / "p", dyadic_rig())
    toml = tmp_path / "p" / "project.toml"
    before = _digest(toml)
    cams, audio = {"A_centre": str(d / "A_centre.mov")}, {}
    if case == "garbage":
        (d / "bad.mov").write_bytes(b"not a video" * 1000)
        cams = {"A_centre": str(d / "bad.mov")}
    elif case == "no_video":
        cams = {"A_centre": str(d / "A.wav")}
    elif case == "stereo_wav":
        write_wav(d / "st.wav", np.zeros((4410, 2)), SR)
        audio = {"A": str(d / "st.wav")}
    elif case == "vfr":
        _vfr_file(d / "vfr.mkv")
        cams = {"A_centre": str(d / "vfr.mkv")}
    elif case == "unknown_camera":
        cams = {"Z_top": str(d / "A_centre.mov")}
    elif case == "truncated":
        data = (d / "A_left.mkv").read_bytes()
        (d / "cut.mkv").write_bytes(data[:2000])
        cams = {"A_centre": str(d / "cut.mkv")}
    with pytest.raises(InputError) as e:
        import_take(project, "T01", cams, audio)
    assert str(e.value)
    assert _digest(toml) == before
    assert Project.open(tmp_path / "p").config.takes == {}


def test_cli_import_json(tmp_path, shoot):
    d, lag = shoot
    Project.create(tmp_path / "p", dyadic_rig())
    r = subprocess.run([sys.executable, "-m", "app.cli", "import", str(tmp_path / "p"), "--take", "T01",
                        "--camera", f"A_centre={d / 'A_centre.mov'}", "--camera", f"A_left={d / 'A_left.mkv'}",
                        "--audio", f"A={d / 'A.wav'}", "--copy", "--json"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["video_offsets"] == {"A_centre": 0, "A_left": 30}
    assert abs(rep["audio_offsets_s"]["A"] - lag) < 1e-3
    assert (tmp_path / "p" / "media" / "T01" / "A_left.mkv").exists()
    r = subprocess.run([sys.executable, "-m", "app.cli", "import", str(tmp_path / "p"), "--take", "T02",
                        "--camera", "A_centre"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "NAME=FILE" in r.stderr and "Traceback" not in r.stderr
