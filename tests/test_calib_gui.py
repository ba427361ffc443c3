"""The Calibration panel offscreen on a small rendered two-camera project: results table, strip with
verdicts, coverage, undoable exclusion + re-solve, and the epipolar check against the true correspondence."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")

from test_calib_fixtures import COLS, ROWS, SQUARE, H, W, make_rig, true_corners  # noqa: E402

from app.gui.main_window import MainWindow  # noqa: E402
from app.jobs import calibrate  # noqa: E402
from app.jobs.base import JobContext  # noqa: E402
from capture.edits import calibration_excluded  # noqa: E402
from capture.media import write_video  # noqa: E402
from capture.project import MediaRef, Project  # noqa: E402
from capture.rig import Board, dyadic_rig  # noqa: E402

pytestmark = pytest.mark.gui


@pytest.fixture
def calibrated(tmp_path):
    rig = make_rig(n_frames=14, seed=7, faults={2: "glare"}, names=("A_left", "A_centre", "A_right"))
    project = Project.create(tmp_path / "p", dyadic_rig(W, H), board=Board(COLS, ROWS, SQUARE))
    (project.root / "media" / "calibration").mkdir(parents=True)
    for cam in ("A_left", "A_centre"):
        rel = f"media/calibration/{cam}.mkv"
        write_video(project.resolve(rel), (cv2.cvtColor(im, cv2.COLOR_GRAY2BGR) for im in rig.images[cam]),
                    fps=Fraction(60000, 1001))
        project.config.calibration_media[cam] = MediaRef(path=rel)
    project.save_config()
    calibrate.run(JobContext(), project, calibrate.Settings.for_project(project, workers=1))
    return project, rig


def test_panel_shows_results_and_excludes_views(qtbot, calibrated):
    project, rig = calibrated
    w = MainWindow()
    qtbot.addWidget(w)
    assert w.open_project(project.root)
    panel = w.panels["Calibration"]
    assert panel.table.rowCount() == 2
    fx = float(panel.table.item(1, 1).text().split()[0])
    assert abs(fx / rig.cameras[panel.table.item(1, 0).text()].K[0, 0] - 1) < 0.01
    assert "±" in panel.table.item(1, 3).text()  # σ beside the principal point
    assert "pair A_left-A_centre: baseline" in panel.notes.text() and " mm" in panel.notes.text()
    panel.camera_box.setCurrentText("A_centre")
    labels = [panel.strip.item(i).text() for i in range(panel.strip.count())]
    assert panel.strip.count() == 14 and "not found" in labels[2] and "used" in labels[0]
    assert panel.coverage_map("A_centre").sum() == panel.views.used.sum() * COLS * ROWS
    # exclude the first used view (a journalled edit, in the store at once), undo, redo; re-solve honours it
    panel.strip.setCurrentRow(0)
    panel.toggle_selected()
    assert panel.excluded("A_centre") == {0} and "excluded" in panel.strip.item(0).text()
    assert calibration_excluded(Project.open(project.root).store) == {"A_centre": [0]}
    assert "excluded" not in w.project.config.stages.get("calibrate", {})      # project.toml untouched
    w.undo_stack.undo()
    assert panel.excluded("A_centre") == set() and "used" in panel.strip.item(0).text()
    w.undo_stack.redo()
    assert calibration_excluded(Project.open(project.root).store) == {"A_centre": [0]}
    panel.run(reuse=True)
    qtbot.waitUntil(lambda: not w.jobs.busy, timeout=60000)
    qtbot.waitUntil(lambda: "excluded" in panel.strip.item(0).text(), timeout=5000)
    assert not panel.views.used[0]


def test_epipolar_curve_passes_through_the_true_match(qtbot, calibrated):
    project, rig = calibrated
    w = MainWindow()
    qtbot.addWidget(w)
    assert w.open_project(project.root)
    panel = w.panels["Calibration"]
    panel.pair_box.setCurrentText("A_left-A_centre")
    a, b = true_corners(rig, "A_left", 5)[10], true_corners(rig, "A_centre", 5)[10]
    curve = panel.epipolar_at(*a)
    seg = np.diff(curve, axis=0)
    d = np.abs(np.cross(np.c_[seg, np.zeros(len(seg))], np.c_[b - curve[:-1], np.zeros(len(seg))])[:, 2])
    d /= np.linalg.norm(seg, axis=1)
    near = np.linalg.norm(curve[:-1] - b, axis=1) < 2 * np.linalg.norm(seg, axis=1).max() + 5
    assert near.any() and d[near].min() < 1.0
    assert len(panel.epi_curve.getData()[0]) == len(curve)


def test_exclusion_survives_a_crash_before_the_store_is_written(qtbot, calibrated, monkeypatch):
    """The edit is on disk (journal, fsynced) before the strip shows it: a crash before the store is written
    leaves it applied when the project is opened again."""
    project, _ = calibrated
    w = MainWindow()
    qtbot.addWidget(w)
    assert w.open_project(project.root)
    panel = w.panels["Calibration"]
    panel.camera_box.setCurrentText("A_left")
    monkeypatch.setattr(type(w.project), "checkpoint", lambda self: 0)   # the process dies before replaying
    panel.strip.setCurrentRow(1)
    panel.toggle_selected()
    monkeypatch.undo()
    frame = int(panel.views.frames[1])
    assert calibration_excluded(Project.open(project.root).store) == {"A_left": [frame]}


def test_thumbnails_open_each_stream_once(qtbot, calibrated, monkeypatch):
    """Switching cameras back and forth opens (and indexes) each footage file once, off the GUI thread."""
    import threading

    import capture.media

    opened = []

    class Counting(capture.media.VideoReader):
        def __init__(self, path, *a, **k):
            opened.append((str(path), threading.current_thread() is threading.main_thread()))
            super().__init__(path, *a, **k)

    monkeypatch.setattr(capture.media, "VideoReader", Counting)
    project, _ = calibrated
    w = MainWindow()
    qtbot.addWidget(w)
    assert w.open_project(project.root)
    panel = w.panels["Calibration"]
    for cam in ("A_centre", "A_left", "A_centre", "A_left"):
        panel.camera_box.setCurrentText(cam)
        panel.wait_thumbnails()
        icons = [panel.strip.item(i).icon() for i in range(panel.strip.count())]
        assert panel.strip.count() == 14 and all(not ic.isNull() for ic in icons), cam
    paths = sorted(p for p, _ in opened)
    assert len(paths) == 2 and paths[0] != paths[1], opened           # one reader per stream
    assert not any(on_gui for p, on_gui in opened if "A_centre" in p), opened   # strips decode off the GUI thread
