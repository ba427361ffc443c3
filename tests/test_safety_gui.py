"""The GUI side of data safety: the import wizard asks before replacing a take; GUI jobs hold the project lock."""

from __future__ import annotations

import tomllib

import pytest

pytest.importorskip("PySide6")
from conftest import make_small_project  # noqa: E402
from safety_fixture import cli_process  # noqa: E402

from app.gui.main_window import MainWindow  # noqa: E402
from app.jobs.base import job_lock  # noqa: E402


def _wizard_for_existing_take(qtbot, root):
    """The import wizard of a window on the small project, set to re-import take T01."""
    from capture.project import Project

    w = MainWindow()
    qtbot.addWidget(w)
    w.set_project(Project.open(root))
    wizard = w.import_dialog()
    wizard.take_edit.setText("T01")
    wizard.add_files([str(root / "media/T01/A_left.mkv")])
    return w, wizard


def test_wizard_asks_before_replacing_and_no_keeps_the_take(qtbot, tmp_path, monkeypatch):
    make_small_project(tmp_path / "p").close()
    before = (tmp_path / "p/project.toml").read_bytes()
    w, wizard = _wizard_for_existing_take(qtbot, tmp_path / "p")
    asked = []
    monkeypatch.setattr(type(wizard), "confirm_replace", lambda self, name: asked.append(name) or False)
    wizard.accept()
    assert asked == ["T01"] and not w.jobs.busy
    assert (tmp_path / "p/project.toml").read_bytes() == before


def test_wizard_replaces_after_yes(qtbot, tmp_path, monkeypatch):
    make_small_project(tmp_path / "p").close()
    w, wizard = _wizard_for_existing_take(qtbot, tmp_path / "p")
    monkeypatch.setattr(type(wizard), "confirm_replace", lambda self, name: True)
    with qtbot.waitSignal(w.jobs.job_finished, timeout=60000):
        wizard.accept()
    take = tomllib.loads((tmp_path / "p/project.toml").read_text())["takes"]["T01"]
    assert sorted(take["cameras"]) == ["A_left"]


def test_a_gui_job_on_a_project_holds_its_lock(tmp_path):
    project = make_small_project(tmp_path / "p")
    with job_lock((project, "T02")):
        cli = cli_process("import", str(project.root), "--take", "T02",
                          "--camera", f"A_left={project.root}/media/T01/A_left.mkv",
                          env={"HEADPOSE_LOCK_WAIT_S": "0.3"})
        _, err = cli.communicate(timeout=120)
    assert cli.returncode == 1 and "is being written by PID" in err and "gui job" in err
    assert "T02" not in project.config.takes
