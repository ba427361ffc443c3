"""The Tracking panel driven offscreen: queue, mouse drag, undo/redo, journal durability, cross-view."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
from conftest import activate  # noqa: E402
from PySide6.QtCore import QEvent, QPointF, Qt  # noqa: E402
from PySide6.QtGui import QMouseEvent  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402
from tracking_fixture import BAD_ERROR, BAD_JUMP, make_tracked_project  # noqa: E402

from app.gui.main_window import MainWindow  # noqa: E402
from app.jobs.tracking_session import TrackingSession  # noqa: E402
from capture.project import Project  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def tracked(tmp_path):
    return make_tracked_project(tmp_path / "tracked")


def open_tracking_panel(qtbot, root, size=(1400, 900)):
    """A main window on `root` showing the Tracking panel with its three views loaded, window active."""
    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(*size)
    w.show()
    w.open_project(root)
    w.show_panel("Tracking")
    p = w.panels["Tracking"]
    qtbot.waitUntil(lambda: p.session is not None and len(p.views) == 3, timeout=20000)
    activate(qtbot, w)
    return w, p


@pytest.fixture
def panel(qtbot, tracked):
    return open_tracking_panel(qtbot, tracked.root)


def drag(view, start_xy, end_xy, steps: int = 6) -> None:
    """A real mouse drag on a StreamView's canvas from image point start_xy to end_xy."""
    canvas = view.canvas
    vp = canvas.viewport()

    def widget_pos(xy):
        scene = view.box.mapViewToScene(QPointF(*xy))
        return QPointF(canvas.mapFromScene(scene))

    p0, p1 = widget_pos(start_xy), widget_pos(end_xy)
    send = QApplication.sendEvent
    send(vp, QMouseEvent(QEvent.Type.MouseButtonPress, p0, vp.mapToGlobal(p0), Qt.MouseButton.LeftButton,
                         Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier))
    for k in range(1, steps + 1):
        p = p0 + (p1 - p0) * (k / steps)
        send(vp, QMouseEvent(QEvent.Type.MouseMove, p, vp.mapToGlobal(p), Qt.MouseButton.NoButton,
                             Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier))
        QApplication.processEvents()
    send(vp, QMouseEvent(QEvent.Type.MouseButtonRelease, p1, vp.mapToGlobal(p1), Qt.MouseButton.LeftButton,
                         Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier))
    QApplication.processEvents()


def test_queue_finds_the_injected_faults_and_keys_jump_there(panel, qtbot):
    w, p = panel
    frames = {(it.camera, it.frame) for it in p.queue_items[:6]}
    assert ("A_centre", BAD_JUMP) in frames and ("A_centre", BAD_ERROR) in frames
    p.setFocus()
    qtbot.keyClick(p, Qt.Key.Key_N)
    assert (p.current_camera, p.frame) == (p.queue_items[0].camera, p.queue_items[0].frame)
    assert "of" in p.queue_count.text()
    qtbot.keyClick(p, Qt.Key.Key_Right)
    assert p.frame == p.queue_items[0].frame + 1


def test_drag_undo_redo_and_the_edit_is_durable(panel, qtbot, tracked):
    w, p = panel
    p.go(10)
    view = p.views["A_centre"]
    before = p.session.streams["A_centre"].landmarks[10, 30].copy()
    target = before + [14.0, -10.0]
    drag(view, before, target)
    moved = p.session.streams["A_centre"].landmarks[10, 30]
    np.testing.assert_allclose(moved, target, atol=1.0)  # one screen pixel of mouse resolution
    assert "saved" in p.saved_label.text()
    on_disk = Project.open(tracked.root).store.array("takes/T01/A_centre/landmarks")[10, 30]
    np.testing.assert_allclose(on_disk, moved, atol=1e-4)   # journalled, then replayed on open
    w.undo_stack.undo()
    np.testing.assert_allclose(p.session.streams["A_centre"].landmarks[10, 30], before, atol=1e-4)
    assert Project.open(tracked.root).store.array("takes/T01/A_centre/point_source")[10, 30] == 1
    w.undo_stack.redo()
    np.testing.assert_allclose(Project.open(tracked.root).store.array("takes/T01/A_centre/landmarks")[10, 30],
                               moved, atol=1e-4)


def test_lasso_selects_and_ctrl_arrow_nudges_the_group(panel, qtbot):
    w, p = panel
    p.go(5)
    view = p.views["A_centre"]
    lm = p.session.streams["A_centre"].landmarks[5]
    eye = lm[36:42]
    lo, hi = eye.min(0) - 1.5, eye.max(0) + 1.5
    view.select_in_polygon(np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]))
    assert set(range(36, 42)) <= view.selected
    sel = sorted(view.selected)
    old = lm[sel].copy()
    p.current_camera = "A_centre"
    p.setFocus()
    qtbot.keyClick(p, Qt.Key.Key_Right, Qt.KeyboardModifier.ControlModifier)
    np.testing.assert_allclose(p.session.streams["A_centre"].landmarks[5, sel], old + [1, 0], atol=1e-6)


def test_editing_centre_moves_reprojections_consistently(panel):
    w, p = panel
    s = p.session
    f, i = 15, 33
    _, err0 = s.reproject(f)
    p.current_camera = "A_centre"
    new = s.streams["A_centre"].landmarks[f, i] + [5.0, 3.0]
    s.move_points("A_centre", f, [i], new[None])
    reproj, err = s.reproject(f)
    assert err["A_centre"][i] > 0.5  # the edit now disagrees a little with the other two views
    for cam in ("A_left", "A_right"):
        curve = s.epipolar_curve("A_centre", cam, new)
        d = np.min(np.linalg.norm(curve - reproj[cam][i], axis=1))
        seg = np.max(np.linalg.norm(np.diff(curve, axis=0), axis=1))
        assert d < seg + 1.0, f"{cam}: reprojection {d:.2f} px off the epipolar curve of the edit"
    assert s.flagged_views(f) == [] or "A_centre" in s.flagged_views(f)


def test_exclusion_span_and_help_overlay(panel, qtbot, tracked):
    w, p = panel
    p.go(50)
    p.set_mark(0)
    p.go(60)
    p.set_mark(1)
    p.exclude_marked()
    assert p.session.excluded(55) and not p.session.excluded(61)
    assert Project.open(tracked.root).store.array("takes/T01/exclusions").tolist() == [[50, 61]]
    assert all(not (50 <= it.frame <= 60) for it in p.queue_items)
    box = p.show_help()
    assert "next / previous frame in the bad-frame queue" in box.text()


def test_state_is_restored_on_reopen(qtbot, tracked):
    w = MainWindow()
    qtbot.addWidget(w)
    w.open_project(tracked.root)
    p = w.panels["Tracking"]
    qtbot.waitUntil(lambda: p.session is not None)
    p.go(77)
    p.current_camera = "A_right"
    p.save_state()
    w2 = MainWindow()
    qtbot.addWidget(w2)
    w2.open_project(tracked.root)
    p2 = w2.panels["Tracking"]
    qtbot.waitUntil(lambda: p2.session is not None)
    assert p2.frame == 77 and p2.current_camera == "A_right"


GUI_EDITOR = r"""
import os, sys, time
os.environ["QT_QPA_PLATFORM"] = "offscreen"
from PySide6.QtWidgets import QApplication
app = QApplication([])
from app.gui.main_window import MainWindow
import numpy as np
w = MainWindow(); w.show(); w.open_project(sys.argv[1]); w.show_panel("Tracking")
p = w.panels["Tracking"]
for _ in range(50):
    app.processEvents()
    if p.session is not None:
        break
p.go(20)
xy = p.session.streams["A_left"].landmarks[20, [7, 8]] + [3.25, -2.5]
p.current_camera = "A_left"
p.on_points_moved("A_left", [7, 8], xy)
print("ACK", p.saved_label.text(), *xy.ravel(), flush=True)
time.sleep(60)
"""


def test_kill_9_after_acknowledged_edit_loses_nothing(tracked):
    proc = subprocess.Popen([sys.executable, "-c", GUI_EDITOR, str(tracked.root)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = ""
    for line in proc.stdout:
        if line.startswith("ACK"):
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert line.startswith("ACK") and "saved" in line
    xy = np.array([float(v) for v in line.split()[-4:]]).reshape(2, 2)
    lm = Project.open(tracked.root).store.array("takes/T01/A_left/landmarks")
    np.testing.assert_allclose(lm[20, [7, 8]], xy, atol=1e-4)


def test_session_without_gui_ranks_and_suggests(tracked):
    s = TrackingSession(tracked, "T01", "A")
    q = s.queue()
    assert q[0].camera == "A_centre" and q[0].frame in (BAD_JUMP, BAD_JUMP + 1, BAD_ERROR)
    s.add_annotation("A_centre", 0)
    sug = s.suggestions("A_centre", 5)
    assert len(sug) == 5 and 0 not in [f for f, _ in sug]
    # the most novel frame is far (in pose) from frame 0
    assert abs(sug[0][0] - 0) > 10


def test_inbetween_runs_as_a_job_and_journals_the_fill(panel, qtbot, tracked, monkeypatch):
    """G fills the marked span on a worker thread; the GUI thread journals the shapes (durable)."""
    import threading

    from app.jobs import tracking_engine
    from capture.store import STATUS

    w, p = panel
    cam = p.current_camera
    s = p.session.streams[cam]
    complete = np.flatnonzero(np.isfinite(s.landmarks).all(axis=(1, 2)))
    a = int(complete[len(complete) // 3])
    b = int(complete[complete > a + 6][0])
    ka, kb = s.landmarks[a].copy(), s.landmarks[b].copy()
    threads = []
    real = tracking_engine.inbetween_fill
    monkeypatch.setattr(tracking_engine, "inbetween_fill",
                        lambda *args: threads.append(threading.current_thread().name) or real(*args))
    monkeypatch.setattr(tracking_engine, "_tracker", lambda *a: (_ for _ in ()).throw(tracking_engine.InputError(
        "no model")))                                                 # no AAM: the fill is linear
    p.go(a)
    p.set_mark(0)
    p.go(b)
    p.set_mark(1)
    p.inbetween()
    qtbot.waitUntil(lambda: not w.jobs.busy and bool(threads), timeout=30000)
    qtbot.waitUntil(lambda: p.session.streams[cam].status[a + 1] == STATUS["interpolated"], timeout=5000)
    assert threads and threads[0] != threading.main_thread().name
    mid = (a + b) // 2
    expect = ka + (kb - ka) * (mid - a) / (b - a)
    assert np.allclose(p.session.streams[cam].landmarks[mid], expect, atol=1e-3)
    stored = Project.open(tracked.root)
    stored.checkpoint()
    assert np.allclose(stored.store.array(f"takes/T01/{cam}/landmarks")[mid], expect, atol=1e-3)
