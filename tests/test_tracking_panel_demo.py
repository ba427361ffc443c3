"""The retrain loop on the tiny demo, driven through real widgets: queue -> drag -> undo/redo -> annotate ->
rebuild (held-out error reported) -> re-track, and the manual edit survives the re-track."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6")
from PySide6.QtCore import Qt  # noqa: E402
from test_tracking_panel import drag, open_tracking_panel  # noqa: E402

from capture.project import Project  # noqa: E402
from capture.store import STATUS  # noqa: E402


def test_retrain_loop_through_the_panel(qtbot, tracked_tiny_demo):
    project = tracked_tiny_demo
    w, p = open_tracking_panel(qtbot, project.root, (1500, 950))
    assert p.queue_items, "the tiny demo has occlusions: the queue cannot be empty"
    # jump to the worst frame of the queue with the keyboard
    p.setFocus()
    qtbot.keyClick(p, Qt.Key.Key_N)
    worst = p.queue_items[0]
    assert (p.current_camera, p.frame) == (worst.camera, worst.frame)
    # pick a frame of that camera with a complete shape to edit (the worst one may have none)
    s = p.session.streams[worst.camera]
    ok = np.flatnonzero(np.isfinite(s.landmarks).all(axis=(1, 2)) & (s.status == STATUS["tracked"]))
    frame = int(ok[np.argmin(np.abs(ok - worst.frame))])
    p.go(frame)
    cam = worst.camera
    before = s.landmarks[frame, 48].copy()  # a mouth corner
    drag(p.views[cam], before, before + [12.0, 8.0])
    moved = s.landmarks[frame, 48].copy()
    assert np.linalg.norm(moved - before) > 5
    w.undo_stack.undo()
    np.testing.assert_allclose(s.landmarks[frame, 48], before, atol=1e-4)
    w.undo_stack.redo()
    np.testing.assert_allclose(s.landmarks[frame, 48], moved, atol=1e-4)
    # add the corrected frame to the training set, rebuild, re-track
    p.current_camera = cam
    qtbot.keyClick(p, Qt.Key.Key_A)
    assert frame in s.annotated
    with qtbot.waitSignal(w.jobs.job_finished, timeout=120000):
        qtbot.keyClick(p, Qt.Key.Key_B)
    assert "held-out error" in p.result_label.text() and "before" in p.result_label.text()
    assert np.isfinite(p.last_rebuild.error_after_px) and p.last_rebuild.held_out >= 1
    with qtbot.waitSignal(w.jobs.job_finished, timeout=180000):
        qtbot.keyClick(p, Qt.Key.Key_T)
    qtbot.waitUntil(lambda: "tracked" in p.result_label.text(), timeout=10000)
    stored = Project.open(project.root).store
    lm = stored.array(f"takes/{p.session.take.name}/{cam}/landmarks")
    st = stored.array(f"takes/{p.session.take.name}/{cam}/status")
    np.testing.assert_allclose(lm[frame, 48], moved, atol=1e-3)  # the manual edit survived the re-track
    assert st[frame] in (STATUS["corrected"], STATUS["annotated"])
