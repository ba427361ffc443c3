"""The Pipeline page on the tiny demo project, offscreen: one row per registry stage, each runs as a job and
its status turns done; an input stage that runs again makes the stage after it stale."""

from __future__ import annotations

import pytest

pytest.importorskip("PySide6")

from app.jobs.stage import STAGES, statuses  # noqa: E402


def test_welcome_page_without_a_project(window):
    page = window.pipeline
    assert page.stack.currentIndex() == 0
    assert window.tabs.tabText(0) == "Pipeline"


@pytest.fixture(autouse=True)
def _no_job_left_running(window):
    """A failing test must not leave a stage running: closing the window would then ask whether to quit."""
    yield
    window.jobs.cancel()
    window.jobs.wait(120_000)


@pytest.fixture
def tiny_both(tracked_tiny_demo):
    """The tracked tiny demo with subject B's cameras annotated and modelled too (not tracked), and tiny
    training settings in project.toml, so every stage can run from the page in a test's time."""
    from app.demo.annotation import choose_training_frames
    from app.demo.scoring.tracking import demo_annotation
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
    project.config.stages["train"] = {"epochs": 2, "hidden": [8, 8], "window": 29, "pad": True,
                                         "batch_size": 16, "threads": 1}
    project.save_config()
    return project


def _run(window, qtbot, name: str, timeout_ms: int = 480_000) -> str:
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
    assert names == ["ingest", "calibrate", "track", "reconstruct", "corpus", "train", "evaluate", "report"]
    assert [page.table.item(i, 0).text() for i in range(len(names))] == [s.title for s in STAGES]
    run = ["calibrate", "track", "reconstruct", "corpus", "train"]
    for name in run:
        assert _run(window, qtbot, name) == "done", page.failures
    titles = {t for t, _ in seen}
    assert titles >= {s.title for s in STAGES if s.name in run}, titles   # every stage reported its progress
    st = statuses(project)
    assert all(st[n].state == "done" for n in run), st
    assert st["ingest"].state == "not run"    # the demo's takes were generated, never imported
    # the tiny corpus has one speaker utterance per subject (train and val) and none left for test: review
    # scores validation instead, and says so
    from learning.corpus_reader import Corpus

    with Corpus(project.root / "exports" / "corpus.h5") as c:
        speech = {s: [u for u in c.split(s) if c.utterances[u].role == "speaker"] for s in ("train", "val", "test")}
    assert speech["train"] and speech["val"] and not speech["test"], speech
    assert _run(window, qtbot, "report") == "done", page.failures
    assert "scored on the val split" in page.notes["report"] and "val split" in page.progress_label.text()
    assert statuses(project)["report"].state == "done"
    assert "split <code>val</code>" in (project.root / "exports" / "report" / "report.html").read_text()
    # an input stage that writes again makes what depends on it stale, and the row says so
    assert statuses(project)["corpus"].state == "done"
    assert _run(window, qtbot, "reconstruct") == "done"
    st = statuses(project)
    assert st["corpus"].state == "stale" and "reconstruction" in st["corpus"].detail, st["corpus"]
    assert page.state_of("corpus") == "stale"
    # a stage that fails keeps its reason on the row (ingest without a take to import: refused input, which
    # changes nothing in the project)
    assert _run(window, qtbot, "ingest") == "failed"
    assert "take name" in page.failures["ingest"] and statuses(project)["ingest"].state == "not run"


def _landmarks(project) -> dict:
    """Every tracked stream's landmarks in the store (and the files of the project folder)."""
    with project.store.read() as f:
        keys = [f"takes/{t}/{c}/landmarks" for t in project.config.takes for c in project.config.rig.camera_names()]
        return {k: f[k][()] for k in keys if k in f}


def test_a_running_stage_can_be_cancelled(window, qtbot, tiny_both):
    import numpy as np

    assert window.open_project(tiny_both.root)
    page = window.pipeline
    before = statuses(tiny_both)["track"].state
    stored = _landmarks(tiny_both)
    files = sorted(p.relative_to(tiny_both.root) for p in tiny_both.root.rglob("*") if p.is_file())
    titles = []
    window.jobs.job_finished.connect(lambda title, _r: titles.append(title))
    assert page.run_stage("track")
    assert page.cancel_button.isEnabled()
    page.cancel_button.click()
    qtbot.waitUntil(lambda: page.running is None, timeout=120_000)
    assert titles == ["Tracking (cancelled)"]
    assert page.state_of("track") == before and "track" not in page.failures
    assert statuses(tiny_both)["track"].state == before   # a cancelled run is no failure
    assert not page.cancel_button.isEnabled() and page.run_buttons["track"].isEnabled()
    after = _landmarks(tiny_both)                      # nothing half-written: the store is as it was
    assert after.keys() == stored.keys() and all(np.array_equal(after[k], stored[k], equal_nan=True) for k in after)
    left = sorted(p.relative_to(tiny_both.root) for p in tiny_both.root.rglob("*") if p.is_file())
    assert [p for p in left if p not in files and p.name != ".lock"] == [], left   # and no stray temp files
