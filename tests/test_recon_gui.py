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


def test_panel_shows_pose_points_and_reruns(qtbot, project) -> None:  # noqa: F811
    p, truth = project.project, project.truth
    run(p, JobContext())
    w = MainWindow()
    qtbot.addWidget(w)
    assert w.open_project(p.root)
    panel = w.panels["Reconstruction"]
    panel.set_take("T1")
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
    assert list(p.store.attrs("/subjects/A/reference")["stable_points"]) == [27, 39, 42]
    np.testing.assert_allclose(p.store.array("/takes/T1/A/pose")[:, :3], truth["A"]["ang"], atol=0.01)
