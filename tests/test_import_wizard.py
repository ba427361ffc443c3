"""The import wizard driven offscreen: drop files, automatic assignment, previews, import job."""

from __future__ import annotations

import pytest

pytest.importorskip("PySide6")
from test_ingest import shoot  # noqa: E402,F401  (fixture)

from app.gui.main_window import MainWindow  # noqa: E402
from capture.project import Project  # noqa: E402
from capture.rig import dyadic_rig  # noqa: E402


def test_wizard_assigns_by_name_previews_and_imports(qtbot, tmp_path, shoot):  # noqa: F811
    d, lag = shoot
    project = Project.create(tmp_path / "p", dyadic_rig())
    w = MainWindow()
    qtbot.addWidget(w)
    w.set_project(project)
    wizard = w.import_dialog()
    wizard.take_edit.setText("T07")
    wizard.add_files([str(d / "A_centre.mov"), str(d / "A_left.mkv"), str(d / "A.wav")])
    cams, audio = wizard.assignment()
    assert cams == {"A_left": str(d / "A_left.mkv"), "A_centre": str(d / "A_centre.mov")}
    assert audio == {"A": str(d / "A.wav")}
    assert not wizard.previews["A_left"].pixmap().isNull()  # a frame of each video is previewed
    wizard.next()
    wizard.next()
    assert "T07" in wizard.summary.text()
    with qtbot.waitSignal(w.jobs.job_finished, timeout=60000):
        wizard.accept()
    qtbot.waitUntil(lambda: wizard.report is not None, timeout=10000)
    assert wizard.report.video_offsets == {"A_left": 30, "A_centre": 0}
    assert abs(wizard.report.audio_offsets_s["A"] - lag) < 1e-3
    assert "T07" in Project.open(tmp_path / "p").config.takes
    assert "T07" in w.browser.take_names()


def test_wizard_refuses_to_import_nothing(qtbot, tmp_path):
    project = Project.create(tmp_path / "p", dyadic_rig())
    w = MainWindow()
    qtbot.addWidget(w)
    w.set_project(project)
    wizard = w.import_dialog()
    wizard.accept()
    assert "at least one camera" in w.last_error.text()
    assert Project.open(tmp_path / "p").config.takes == {}
