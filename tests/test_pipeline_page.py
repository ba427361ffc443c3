"""The Pipeline page on the tiny demo project, offscreen: each stage runs as a job and its status turns done."""

from __future__ import annotations

import pytest

pytest.importorskip("PySide6")

from app.jobs.pipeline import STAGES, statuses  # noqa: E402


def test_welcome_page_without_a_project(window):
    page = window.pipeline
    assert page.stack.currentIndex() == 0
    assert window.tabs.tabText(0) == "Pipeline"


@pytest.fixture
def tiny_both(tracked_tiny_demo):
    """The tracked tiny demo with subject B's cameras annotated and modelled too (not tracked), and tiny
    training settings in project.toml, so every stage can run from the page in a test's time."""
    from app.demo.scoring.tracking import demo_annotation
    from app.jobs.track import choose_training_frames
    from capture import groundtruth
    from tracking.annotations import annotate, build_camera_model

    project = tracked_tiny_demo
    gt = groundtruth.load(project.root)
    take = sorted(project.config.takes)[0]
    for cam in ("B_left", "B_centre", "B_right"):
        labels, usable = demo_annotation(gt, take, cam, "B")
        for fr in choose_training_frames(gt.pose[take]["B"], usable, 6, labels, 3):
            annotate(project, take, cam, fr, labels[fr], len(labels))
    project.checkpoint()
    for cam in ("B_left", "B_centre", "B_right"):
        build_camera_model(project, cam)
    project.config.stages["corpus"] = {"test_fraction": 0.45, "val_fraction": 0.5}   # a few utterances each
    project.config.stages["training"] = {"epochs": 2, "hidden": [8, 8], "window": 29, "pad": True,
                                         "batch_size": 16, "threads": 1}
    project.save_config()
    return project


def _run(window, qtbot, name: str, timeout_ms: int = 240_000) -> str:
    """Run stage `name` from the page and wait until it is no longer running; its shown state."""
    page = window.pipeline
    assert page.run_stage(name)
    assert page.state_of(name) == "running"
    qtbot.waitUntil(lambda: page.running is None, timeout=timeout_ms)
    return page.state_of(name)


def test_stages_run_from_the_page_and_turn_done(window, qtbot, tiny_both):
    project = tiny_both
    assert window.open_project(project.root)
    page = window.pipeline
    assert page.stack.currentIndex() == 1
    seen = []
    window.jobs.job_progress.connect(lambda title, f, msg: seen.append((title, f)))
    names = [s.name for s in STAGES]
    assert names == ["calibration", "tracking", "reconstruction", "corpus", "training", "review"]
    for name in names[:-1]:
        assert _run(window, qtbot, name) == "done", page.failures
    titles = {t for t, _ in seen}
    assert titles >= {s.title for s in STAGES[:-1]}, titles   # every stage reported its progress
    st = statuses(project)
    assert all(st[n].state == "done" for n in names[:-1]), st
    # the tiny demo's test split holds listener utterances only: review fails, and its row says why
    assert _run(window, qtbot, "review") == "failed"
    assert "test" in page.failures["review"] and "speaker" in page.failures["review"]
    # an input stage that writes again makes what depends on it stale
    assert _run(window, qtbot, "reconstruction") == "done"
    assert statuses(project)["corpus"].state in ("stale", "done")


def test_a_running_stage_can_be_cancelled(window, qtbot, tiny_both):
    assert window.open_project(tiny_both.root)
    page = window.pipeline
    before = statuses(tiny_both)["tracking"].state
    titles = []
    window.jobs.job_finished.connect(lambda title, _r: titles.append(title))
    assert page.run_stage("tracking")
    assert page.cancel_button.isEnabled()
    page.cancel_button.click()
    qtbot.waitUntil(lambda: page.running is None, timeout=120_000)
    assert titles == ["Tracking (cancelled)"]
    assert page.state_of("tracking") == before and "tracking" not in page.failures
    assert not page.cancel_button.isEnabled() and page.run_buttons["tracking"].isEnabled()
