"""Tracking panel: propose generic landmarks as a background job, list them as auto, accept or correct them."""

from __future__ import annotations

import pytest
from PySide6.QtCore import Qt

from app.cli import main
from app.gui.main_window import MainWindow
from capture.project import Project
from tracking import generic_landmarks as gl
from tracking.annotations import collect


@pytest.mark.skipif(not gl.available(), reason="the [landmarks] extra (dlib-bin) is not installed")
def test_propose_accept_and_correct_in_the_panel(qtbot, shared_data, tmp_path):
    clip = shared_data / "video" / "grid" / "id2_vcd_swwp2s.mpg"
    root = tmp_path / "p"
    assert main(["new", str(root), "--fps", "25", "--subject", "S1=cam"]) == 0
    assert main(["import", str(root), "--take", "T01", "--camera", f"cam={clip}", "--audio", f"S1={clip}"]) == 0
    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    w.open_project(root)
    w.show_panel("Tracking")
    panel = w.panels["Tracking"]
    qtbot.waitUntil(lambda: panel.session is not None and len(panel.views) == 1, timeout=20000)
    panel.propose_frames, panel.propose_samples = 4, 16
    qtbot.mouseClick(panel.propose_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: panel.annotation_list.count() == 4, timeout=60000)
    texts = [panel.annotation_list.item(i).text() for i in range(4)]
    assert all(t.endswith("auto") for t in texts)
    frames = sorted(panel.session.streams["cam"].kinds)
    panel.go(frames[0])
    assert "training (auto)" in panel.views["cam"].title.text()
    qtbot.mouseClick(panel.accept_button, Qt.MouseButton.LeftButton)
    xy = panel.session.streams["cam"].landmarks[frames[1], [30]] + 1.5
    panel.session.move_points("cam", frames[1], [30], xy)  # what a drag in the view ends in
    project = Project.open(root)
    aset = collect(project, "cam")
    kinds = dict(zip([f for _, f in aset.items], aset.kinds))
    assert kinds[frames[0]] == "accepted" and kinds[frames[1]] == "corrected"
    assert kinds[frames[2]] == "auto" and kinds[frames[3]] == "auto"
    moved = aset.landmarks[[f for _, f in aset.items].index(frames[1])][30]
    assert moved == pytest.approx(xy[0], abs=1e-3)
    assert [f for _, f in collect(project, "cam", exclude_auto=True).items] == sorted(frames[:2])
