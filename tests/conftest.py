"""Shared fixtures: a small hand-built project with real media, the shared real-data folder."""

from __future__ import annotations

import os
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

# Qt must never touch the user's settings or need a display in tests.
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ["XDG_CONFIG_HOME"] = tempfile.mkdtemp(prefix="headpose-test-config-")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    """../shared/data, or skip the test when it is not beside the checkout."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED_DATA


def counter_frame(i: int, h: int = 64, w: int = 48) -> np.ndarray:
    """A frame whose content encodes its index (exactly recoverable from a lossless file)."""
    img = np.full((h, w, 3), (i * 5) % 256, np.uint8)
    img[:4, :4] = (i % 256, (i // 256) % 256, 200)
    return img


def make_small_project(root: Path, frames: int = 90, cameras: tuple[str, ...] = ("A_left", "A_centre")):
    """A project with one take: lossless videos with counter frames and a 44.1 kHz WAV (a 440 Hz burst)."""
    from capture.media import write_video, write_wav
    from capture.project import MediaRef, Project, Take
    from capture.rig import dyadic_rig

    project = Project.create(root, dyadic_rig(width=48, height=64), name="small")
    rate = Fraction(60000, 1001)
    take = Take(name="T01", frames=frames, scene="A-01-0001")
    for cam in cameras:
        rel = f"media/T01/{cam}.mkv"
        write_video(root / rel, (counter_frame(i) for i in range(frames)), rate, start_timecode="01:00:00;00")
        take.cameras[cam] = MediaRef(path=rel, start_timecode="01:00:00;00")
    sr = 44100
    t = np.arange(int(sr * frames / float(rate))) / sr
    audio = 0.5 * np.sin(2 * np.pi * 440 * t) * (t > 0.5)
    write_wav(root / "media/T01/A.wav", audio, sr)
    take.audio["A"] = MediaRef(path="media/T01/A.wav")
    project.add_take(take)
    return project


@pytest.fixture
def small_project(tmp_path: Path):
    """A freshly built small project (see make_small_project)."""
    return make_small_project(tmp_path / "small")


def activate(qtbot, window) -> None:
    """Make a window the active one, as the window manager does on a click (keyboard shortcuts need it)."""
    window.activateWindow()
    window.windowHandle().requestActivate()
    qtbot.waitUntil(window.isActiveWindow, timeout=5000)


@pytest.fixture(scope="session")
def tracked_tiny_demo_base(tmp_path_factory):
    """Tiny demo, subject A's cameras annotated at extreme poses, AAMs built, tracked (built once per session)."""
    from app.demo.annotation import choose_training_frames
    from app.demo.scoring.tracking import demo_annotation
    from app.jobs import track
    from app.jobs.base import JobContext
    from capture import groundtruth
    from capture.synthetic import generate
    from tracking.annotations import annotate, build_camera_model

    project = generate(tmp_path_factory.mktemp("demo") / "tiny", size="tiny", seed=0)
    gt = groundtruth.load(project.root)
    take = sorted(project.config.takes)[0]
    cams = ["A_left", "A_centre", "A_right"]
    for cam in cams:
        labels, usable = demo_annotation(gt, take, cam, "A")
        for fr in choose_training_frames(gt.pose[take]["A"], usable, 6, labels, 3):  # + open and shut mouths
            annotate(project, take, cam, fr, labels[fr], len(labels))
    project.checkpoint()
    for cam in cams:
        build_camera_model(project, cam)
    track.run(JobContext(), project, track.Settings(cameras=cams))
    return project.root


@pytest.fixture
def tracked_tiny_demo(tracked_tiny_demo_base, tmp_path):
    """A private copy of the tracked tiny demo (tests may edit it)."""
    import shutil

    from capture.project import Project

    root = tmp_path / "tiny"
    shutil.copytree(tracked_tiny_demo_base, root)
    return Project.open(root)


@pytest.fixture
def window(qtbot):
    """The main window, shown offscreen, that never saves its layout (tests must not change the next launch)."""
    from app.gui.main_window import MainWindow

    win = MainWindow()
    win.persist_layout = False
    qtbot.addWidget(win)
    win.show()
    return win
