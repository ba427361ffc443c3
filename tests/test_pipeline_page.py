"""The Pipeline page on the tiny demo project, offscreen: each stage runs as a job and its status turns done."""

from __future__ import annotations

import pytest

pytest.importorskip("PySide6")

from app.jobs.pipeline import statuses  # noqa: E402


def test_welcome_page_without_a_project(window):
    page = window.pipeline
    assert page.stack.currentIndex() == 0
    assert window.tabs.tabText(0) == "Pipeline"


def _run(window, qtbot, name: str, timeout_ms: int = 240_000) -> str:
    """Run stage `name` from the page and wait until it is no longer running; its shown state."""
    page = window.pipeline
    assert page.run_stage(name)
    assert page.state_of(name) == "running"
    qtbot.waitUntil(lambda: page.running is None, timeout=timeout_ms)
    return page.state_of(name)


def test_stages_run_from_the_page_and_turn_done(window, qtbot, tracked_tiny_demo):
    project = tracked_tiny_demo
    assert window.open_project(project.root)
    page = window.pipeline
    assert page.stack.currentIndex() == 1
    seen = []
    window.jobs.job_progress.connect(lambda title, f, msg: seen.append((title, f)))
    for name in ("calibration", "reconstruction", "corpus"):
        assert _run(window, qtbot, name) == "done", page.failures
    assert {t for t, _ in seen} >= {"Calibration", "Reconstruction", "Corpus"}
    assert max(f for t, f in seen if t == "Corpus") == pytest.approx(1.0)
    st = statuses(project)
    assert st["calibration"].state == "done" and st["reconstruction"].state == "done"
    assert st["corpus"].state == "done"
    # the tiny demo is too small to train on: the stage fails and the row keeps the reason
    assert _run(window, qtbot, "training") == "failed"
    assert page.failures["training"]


def test_a_running_stage_can_be_cancelled(window, qtbot, tracked_tiny_demo):
    assert window.open_project(tracked_tiny_demo.root)
    page = window.pipeline
    before = statuses(tracked_tiny_demo)["tracking"].state
    titles = []
    window.jobs.job_finished.connect(lambda title, _r: titles.append(title))
    assert page.run_stage("tracking")
    assert page.cancel_button.isEnabled()
    page.cancel_button.click()
    qtbot.waitUntil(lambda: page.running is None, timeout=120_000)
    assert titles == ["Tracking (cancelled)"]
    assert page.state_of("tracking") == before and "tracking" not in page.failures
    assert not page.cancel_button.isEnabled() and page.run_buttons["tracking"].isEnabled()
