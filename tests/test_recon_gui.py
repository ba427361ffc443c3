"""The Reconstruction panel offscreen: shows a reconstructed take, follows frames, suggests and re-runs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")

from test_recon_job import FRAMES, NEUTRAL, project, run  # noqa: E402, F401 - the project fixture

from app.gui.main_window import MainWindow  # noqa: E402
from app.jobs.base import JobContext  # noqa: E402

pytestmark = pytest.mark.gui


def _reconstructed_panel(qtbot, p):
    """Reconstruct the project, open it in a window and show take T1 in its Reconstruction panel."""
    run(p, JobContext())
    w = MainWindow()
    qtbot.addWidget(w)
    assert w.open_project(p.root)
    panel = w.panels["Reconstruction"]
    panel.set_take("T1")
    return w, panel


def test_panel_shows_pose_points_and_reruns(qtbot, project) -> None:  # noqa: F811
    p, truth = project.project, project.truth
    w, panel = _reconstructed_panel(qtbot, p)
    assert panel.subject == "A"
    # pose trajectories hold the stored nod/yaw/roll in degrees, on a 59.94 fps time axis
    x, y = panel.angle_curves[1].getData()
    np.testing.assert_allclose(y, truth["A"]["ang"][:, 1], atol=0.01)
    assert x[-1] == pytest.approx((FRAMES - 1) * 1001 / 60000)
    # the frame's points in the front view are the seat-frame shape (x, y)
    panel.set_frame(30)
    _, _, _, pts, stable = panel.views["front (x, y)"]
    px, py = pts.getData()
    seat = truth["A"]["world"][30]  # subject A's seat frame is the world frame here
    np.testing.assert_allclose(px, seat[:, 0] - panel.data["seat_origin"][0], atol=0.05)
    assert len(stable.getData()[0]) == 8
    # after rigid removal the stable points stay still over the span; before, they move with the head
    bx, _ = panel.before_curve.getData()
    ax_, _ = panel.after_curve.getData()
    assert len(bx) == len(ax_) > 0
    assert panel.stats_table.item(1, 1).text() == f"{truth['A']['ang'][:, 1].max():.2f}"
    # suggestions find the still neutral frames and mutually rigid points
    panel.suggest()  # a background job (reconstruct.suggest_reference): the GUI thread never searches
    qtbot.waitUntil(lambda: "suggested" in panel.info.text(), timeout=60_000)
    assert panel.span_stop.value() <= NEUTRAL
    assert len(panel.stable_indices()) == 8
    # the suggestion's rigidity (mm) is shown: the chosen points' RMS motion in the head frame, well under 1 mm
    # on this jitter-free rig, and the set is spread (coverage of the whole face's lever arm)
    info = panel.info.text()
    rigidity = float(info.split("rigidity ")[1].split(" mm")[0])
    assert 0.0 <= rigidity < 1.0 and float(info.split("coverage ")[1]) > 0.3
    # re-run with 3 explicit stable points in the background; the store and the panel follow
    panel.stable_edit.setText("27,39,42")
    panel.rerun()
    qtbot.waitUntil(lambda: not w.jobs.busy, timeout=30000)
    qtbot.waitUntil(lambda: panel.stable_edit.text() == "27,39,42", timeout=5000)
    assert panel.stable_edit.toolTip() == "stable points: 27,39,42"     # a list longer than the field, on hover
    assert list(p.store.attrs("/subjects/A/reference")["stable_points"]) == [27, 39, 42]
    np.testing.assert_allclose(p.store.array("/takes/T1/A/pose")[:, :3], truth["A"]["ang"], atol=0.01)


def test_a_nod_spike_beside_a_pose_gap_is_flagged_in_the_panel(qtbot, project) -> None:  # noqa: F811
    """The reconstructed take (random poses: its typical step is large) lists no suspicious frame; with a smooth
    pose stored instead, a 12-frame gap in it and a 20° nod on the first pose after it, the panel lists that
    frame with its reason and shades it."""
    from app.gui.widgets.legend import FLAGGED_RGB, FLAGGED_TEXT
    from app.gui.widgets.stream_view import SOURCE_COLOURS
    from capture.store import write_array

    p = project.project
    w, panel = _reconstructed_panel(qtbot, p)
    assert panel.flag_table.rowCount() == 0 and not panel.flag_regions
    assert "no suspicious pose frame" in panel.flag_label.text() and FLAGGED_TEXT in panel.flag_label.text()
    pose = p.store.array("/takes/T1/A/pose").astype(np.float32)
    t = np.arange(len(pose)) / float(p.config.rig.frame_rate)
    pose[:, :3] = np.stack([4 * np.sin(4 * t), 6 * np.sin(2.5 * t + 1), 2 * np.sin(5 * t + 2)], axis=1)
    pose[20:32] = np.nan
    pose[32, 0] += 20.0
    with p.store.transaction() as f:
        write_array(f, "/takes/T1/A/pose", pose, units="deg, mm", stage="test")
    panel.reload()
    assert panel.flag_table.rowCount() == 1
    cells = [panel.flag_table.item(0, c).text() for c in range(3)]
    jump = abs(float(pose[32, 0]) - float(pose[33, 0]))
    assert cells == ["32", "1", f"nod jumps {jump:.1f}° beside a 12-frame gap"]
    assert "1 suspicious pose span" in panel.flag_label.text()
    fps = float(p.config.rig.frame_rate)
    [region] = panel.flag_regions
    lo, hi = region.getRegion()
    assert lo < 32 / fps < hi and hi - lo == pytest.approx(1 / fps)
    for rgb in SOURCE_COLOURS.values():   # its own colour: no status colour means "flagged"
        assert np.linalg.norm(np.subtract(FLAGGED_RGB, rgb)) > 40
    panel._flag_jump(0)
    assert panel.frame == 32
