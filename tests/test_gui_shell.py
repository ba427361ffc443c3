"""The GUI shell driven offscreen with pytest-qt: open a project, pick a take, step frames, see the cursor."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
from conftest import activate  # noqa: E402
from PySide6.QtCore import Qt  # noqa: E402

from app.gui.main_window import MainWindow  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def window(qtbot):
    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    return w


def test_open_project_select_take_and_step_with_keyboard(window, qtbot, small_project):
    assert window.open_project(small_project.root)
    assert window.browser.take_names() == ["T01"]
    qtbot.waitUntil(lambda: window.current_take == "T01")
    activate(qtbot, window)
    viewer = window.viewer
    viewer.setFocus()
    assert viewer.frame_index == 0
    first = viewer.image.image.copy()
    qtbot.keyClick(viewer, Qt.Key.Key_Right)
    assert viewer.frame_index == 1
    qtbot.keyClick(viewer, Qt.Key.Key_Right, Qt.KeyboardModifier.ShiftModifier)
    assert viewer.frame_index == 11
    qtbot.keyClick(viewer, Qt.Key.Key_Left)
    assert viewer.frame_index == 10
    # the cursor on the waveform follows the frame clock (10 frames at 59.94 fps)
    assert viewer.cursor.value() == pytest.approx(10 * 1001 / 60000)
    # the picture changed and shows frame 10's content (counter encoded in the pixels)
    assert not np.array_equal(first, viewer.image.image)
    assert viewer.image.image[10, 10, 0] == (10 * 5) % 256
    qtbot.keyClick(viewer, Qt.Key.Key_End)
    assert viewer.frame_index == 89
    x, y = viewer.wave_curve.getData()
    assert len(x) > 100 and np.nanmax(y) == pytest.approx(0.5, abs=0.05)


def test_bad_project_shows_an_error_dialog_not_a_traceback(window, tmp_path):
    assert not window.open_project(tmp_path / "nothing")
    box = window.last_error
    assert "not a project folder" in box.text()
    assert "Traceback" not in box.text() + box.informativeText()
    assert window.project is None


def test_six_panels_are_registered(window):
    names = [window.tabs.tabText(i) for i in range(window.tabs.count())]
    assert names == ["Pipeline", "Viewer", "Capture", "Calibration", "Tracking", "Reconstruction", "Corpus", "Training",
                     "Review"]


def test_job_runs_off_the_gui_thread_and_can_be_cancelled(window, qtbot):
    seen = {}
    gate = threading.Event()

    def job(ctx):
        seen["thread"] = threading.current_thread()
        for i in range(1000):
            gate.wait(0.01)
            ctx.report(i / 1000, f"step {i}")
        return "finished"

    with qtbot.waitSignal(window.jobs.job_finished, timeout=20000) as blocker:
        assert window.run_job(job, title="slow")
        qtbot.waitUntil(lambda: window.jobs.bar.value() > 0, timeout=5000)
        window.jobs.cancel()
    assert "cancelled" in blocker.args[0]
    assert seen["thread"] is not threading.main_thread()
    assert not window.jobs.busy


def test_failed_job_becomes_a_dialog(window, qtbot):
    from geometry.errors import InputError

    def job(ctx):
        raise InputError("board never found", path="calib/A_left.mkv", hint="check the inner-corner count")

    with qtbot.waitSignal(window.jobs.job_failed, timeout=10000):
        window.run_job(job, title="calibrate")
    assert "board never found" in window.last_error.text()
    assert "inner-corner" in window.last_error.informativeText()


def test_screenshot_of_main_window(window, qtbot, small_project, tmp_path):
    window.open_project(small_project.root)
    qtbot.waitUntil(lambda: window.current_take == "T01")
    shot = tmp_path / "main.png"
    assert window.grab().save(str(shot))
    from PySide6.QtGui import QImage

    img = QImage(str(shot))
    assert img.width() > 400 and img.height() > 300


def test_recent_projects_remembered(window, small_project):
    window.open_project(small_project.root)
    assert window.recent_projects()[0] == str(small_project.root.resolve())
    assert window.recent_menu.actions()[0].text() == str(small_project.root.resolve())


def test_cli_gui_screenshot(small_project, tmp_path):
    shot = tmp_path / "cli.png"
    r = subprocess.run([sys.executable, "-m", "app.cli", "gui", str(small_project.root), "--panel", "Viewer",
                        "--screenshot", str(shot)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert shot.stat().st_size > 1000


def test_one_frame_cursor_across_panels_with_a_lock(window, qtbot, small_project):
    assert window.open_project(small_project.root)
    qtbot.waitUntil(lambda: window.current_take == "T01")
    tracking, viewer = window.panels["Tracking"], window.viewer
    qtbot.waitUntil(lambda: tracking.session is not None, timeout=10000)
    tracking.go(5)                                             # step in the Tracking panel ...
    assert window.frame == 5 and viewer.frame_index == 5       # ... the Viewer follows
    viewer.show_frame(12)                                      # step in the Viewer ...
    assert tracking.frame == 12                                # ... the Tracking panel follows
    tracking.frame_lock().setChecked(True)
    viewer.show_frame(20)
    assert window.frame == 20 and tracking.frame == 12         # a locked panel keeps its own frame
    tracking.go(30)
    assert viewer.frame_index == 20                            # and does not move the others
    tracking.frame_lock().setChecked(False)
    viewer.show_frame(25)
    assert tracking.frame == 25


def test_close_project_clears_every_panel(window, qtbot, small_project):
    assert window.open_project(small_project.root)
    qtbot.waitUntil(lambda: window.panels["Tracking"].session is not None, timeout=10000)
    assert window.panels["Tracking"].views
    window.set_project(None)
    tracking = window.panels["Tracking"]
    assert tracking.session is None and not tracking.views and not tracking.timelines
    assert tracking.frame_label.text() == "no take"
    for title, panel in window.panels.items():
        if title != "Pipeline":
            assert "No project is open" in panel.empty_hint, title


def test_close_project_leaves_no_stale_data_and_switching_reloads(window, qtbot, tracked_tiny_demo, small_project):
    """Every panel empties its tables, lists and plots on Close project; opening another project shows its own."""
    import json

    project = tracked_tiny_demo
    run = project.root / "models" / "runs" / "r1"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"model": "blstm", "subject": "A", "corpus": "c.h5"}))
    (run / "metrics.jsonl").write_text(json.dumps({"event": "epoch", "train_loss": 1.0, "val_loss": 0.5,
                                                   "epoch_time_s": 1.0, "lr": 0.001}))
    assert window.open_project(project.root)
    p = window.panels
    qtbot.waitUntil(lambda: p["Tracking"].session is not None, timeout=20000)
    corpus, training, review = p["Corpus"], p["Training"], p["Review"]
    assert corpus.table.model_.rowCount() > 0
    assert training.runs_list.count() == 1 and review.run_box.count() == 1
    corpus.show_row(corpus.view[0])
    assert len(corpus.wave_curve.getData()[0] if corpus.wave_curve.getData()[0] is not None else []) > 0
    window.set_project(None)
    assert corpus.table.model_.rowCount() == 0 and corpus.current is None
    assert corpus.wave_curve.getData()[0] is None or len(corpus.wave_curve.getData()[0]) == 0
    assert training.runs_list.count() == 0 and not training.corpus_edit.text() and not training.peek_curves
    assert review.run_box.count() == 0 and review.utt_list.count() == 0
    cal = p["Calibration"]
    assert cal.table.rowCount() == 0 and cal.strip.count() == 0 and cal.camera_box.count() == 0
    assert all(img.image is None for _pw, img, _pts in cal.epi_views)
    assert p["Reconstruction"].data == {} and p["Reconstruction"].subject_box.count() == 0
    # another project: every panel shows its own content, nothing of the first; the shown tab loads at once, so
    # show the Pipeline page (a tab remembered from an earlier test could be the Corpus one)
    window.tabs.setCurrentIndex(0)
    assert window.tabs.currentWidget() is not corpus
    assert window.open_project(small_project.root)
    qtbot.waitUntil(lambda: p["Tracking"].session is not None, timeout=20000)
    assert p["Tracking"].session.project.root == small_project.root
    assert corpus.editor is None  # a panel not shown yet has not loaded the project (lazy) ...
    assert p["Corpus"] is corpus and corpus.editor.project.root == small_project.root  # ... until asked for
    assert training.runs_list.count() == 0 and review.run_box.count() == 0
    assert "small" in window.windowTitle()


def test_stepping_in_any_panel_moves_every_unlocked_cursor(window, qtbot, small_project):
    """Viewer, Tracking and Reconstruction share one frame cursor; a locked panel keeps its own frame."""
    assert window.open_project(small_project.root)
    qtbot.waitUntil(lambda: window.panels["Tracking"].session is not None, timeout=10000)
    tracking, recon, viewer = window.panels["Tracking"], window.panels["Reconstruction"], window.viewer
    recon.step(7)                                                  # Reconstruction steps ...
    assert (window.frame, viewer.frame_index, tracking.frame, recon.frame) == (7, 7, 7, 7)
    tracking.go(15)                                                # ... Tracking steps ...
    assert (viewer.frame_index, recon.frame) == (15, 15)
    viewer.show_frame(3)                                           # ... the Viewer steps
    assert (tracking.frame, recon.frame) == (3, 3)
    recon.frame_lock().setChecked(True)
    tracking.go(40)
    assert viewer.frame_index == 40 and recon.frame == 3           # locked: keeps its frame
    recon.step(-1)
    assert recon.frame == 2 and window.frame == 40 and tracking.frame == 40   # and moves no one else
    recon.frame_lock().setChecked(False)
    recon.step(1000)                                               # clamped to the take's last frame
    assert recon.frame == tracking.frame == viewer.frame_index == small_project.config.takes["T01"].frames - 1


def test_f1_help_of_every_panel_explains_its_plots(window):
    """F1 works in every panel; the Tracking help names every point colour and every timeline mark."""
    from app.gui.widgets.legend import TIMELINE_MARKS, VIEW_MARKS
    from capture.store import STATUS_NAMES

    for title, panel in window.panels.items():
        keys = dict(panel.shortcut_rows())
        assert "F1" in keys, title
        html = panel.help_html()
        assert len(panel.HELP) > 200 and "F1" in html, title
    text = window.panels["Tracking"].help_html()
    for name in STATUS_NAMES.values():
        assert name.replace("_", " ") in text, name
    for _mark, what in TIMELINE_MARKS:
        assert what in text, what
    for _mark, _colour, what in VIEW_MARKS:
        assert what in text, what
    cal = window.panels["Calibration"].help_html()
    assert "Ctrl+K" in cal and "epipolar" in cal and "px" in cal
    box = window.panels["Review"].show_help()
    assert "ground truth" in box.text()
    box.close()
