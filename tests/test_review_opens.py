"""The app opens on the result: a small trained project (two tiny BLSTMs on the synthetic corpus, evaluated
through the evaluate stage) opened in the window shows truth, prediction, nulls and a verdict with no click,
the Training panel its newest run's curves, the Animation tab a frame; the overfit flag on the run that
stopped learning at once and not on the one that learns."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("PySide6")
import trained_fixture  # noqa: E402

from app.jobs import evaluate  # noqa: E402

trained_project = trained_fixture.trained_project   # the session fixture, shared with test_screenshots


def _summary(project, name: str) -> dict:
    return json.loads((project.root / "models" / "runs" / name / "summary.json").read_text(encoding="utf-8"))


def test_overfit_flag_on_the_stuck_run_only(trained_project):
    learns, stuck = _summary(trained_project, "learns"), _summary(trained_project, "stuck")
    assert learns["best_epoch"] > 1 and "overfit" not in learns
    assert stuck["best_epoch"] == 1 and stuck["overfit"]["rule"] == "best_epoch_first"


def test_second_evaluation_adds_and_nulls_are_stored(trained_project):
    ev = evaluate.load(trained_project)
    assert set(ev.results) == {"learns", "stuck"} and ev.newest() == "stuck"
    pair = ev.pairs("stuck")[0]
    best = ev.results["stuck"]["summary"]["margins"]["cca_pooled"]["best_null"]
    assert {f"best:{best}", "mean_pose", "smooth_random_lo", "smooth_random_hi"} <= set(pair.nulls)
    assert pair.nulls["mean_pose"].shape == pair.truth.shape
    assert ev.verdicts()["stuck"]["overfit"]["rule"] == "best_epoch_first"


def test_window_opens_on_the_result(trained_project, window, qtbot):
    from app.gui.panels.review import POSE_ONLY

    assert window.open_project(trained_project.root)
    review = window.panels["Review"]
    ev = evaluate.load(trained_project)
    assert review.run_box.currentText() == "stuck" and review.utt_list.currentRow() == 0
    curves = review.curves
    best = ev.results["stuck"]["summary"]["margins"]["cca_pooled"]["best_null"]
    assert {"ground truth", "prediction", f"best null: {best}", "mean pose",
            "smooth random motion (5-95 %)"} <= set(curves)
    pair = ev.pairs("stuck")[0]
    x, y = curves["ground truth"].getData()
    assert np.allclose(y, pair.truth[: len(y), 0]) and len(y) == min(len(pair.truth), len(pair.pred))
    assert np.allclose(curves["prediction"].getData()[1], pair.pred[: len(y), 0])
    assert np.allclose(curves[f"best null: {best}"].getData()[1], pair.nulls[f"best:{best}"][: len(y), 0])
    lines = review.verdict_lines()
    assert set(lines) == {"learns", "stuck"} and "overfit: best validation loss at the first epoch" in lines["stuck"]
    assert "pooled CCA" in review.verdict_label.text() and "overfit" not in lines["learns"]
    assert "p = " in review.margins_label.text() and "margin" in review.margins_label.text()
    px = review.anim_label.pixmap()
    assert px is not None and not px.isNull() and review.anim_caption == POSE_ONLY
    training = window.panels["Training"]
    assert training._runs[training.runs_list.currentRow()].name == "stuck"
    xs, ys = training.val_curve.getData()
    assert list(xs) == [1, 2, 3] and np.allclose(ys, [h["val_loss"] for h in _summary(trained_project, "stuck")
                                                      ["history"]])
    assert "OVERFIT" in training.info.text()


def test_training_panel_runs_the_train_stage_in_a_child(trained_project, window, qtbot, tmp_path):
    """Start with a project open: the train stage runs through a RunStageCommand in a child process and
    writes the same stages/train.json record as any stage run."""
    import shutil

    from app.jobs import train

    root = tmp_path / "copy"
    shutil.copytree(trained_project.root, root)
    assert window.open_project(root)
    panel = window.panels["Training"]
    panel.wait_preview()
    panel.epochs.setValue(2)
    panel.window_steps.setValue(29)
    panel.subject_edit.setText("A")
    panel.extra.setText("--hidden 8 --max-windows 64 --threads 1")
    out = root / "models" / "runs" / "from-gui"
    panel.out_edit.setText(str(out))
    panel.start()
    assert panel.proc is not None
    qtbot.waitUntil(lambda: panel.proc is None, timeout=180_000)
    rec = train.load(window.project)
    assert rec is not None and rec.run_dir == str(out), panel.last_error
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert rec.summary["best_val_loss"] == summary["best_val_loss"] and summary["epochs_run"] == 2
    assert "from-gui" in [p.name for p in panel._runs]


def test_report_reads_the_stored_evaluation(trained_project, tmp_path, monkeypatch):
    """`report` writes from evaluate.load() (nothing is evaluated again) and opens with contents and the overall
    verdict, one section per run; the evaluate stage imports nothing from report."""
    import ast
    from pathlib import Path

    import learning.evaluate
    from app.jobs import report
    from app.jobs.base import JobContext

    def again(*_a, **_k):
        raise AssertionError("the report evaluated a run again instead of reading the stored evaluation")

    monkeypatch.setattr(learning.evaluate, "evaluate_run_pairs", again)
    out = tmp_path / "r.html"
    res = report.run(JobContext(), trained_project, report.Settings(out=str(out)))
    text = out.read_text(encoding="utf-8")
    assert res.report == str(out) and set(res.runs) == {"learns", "stuck"}
    assert text.index("Contents") < text.index("Overall verdict") < text.index("id='run-learns'")
    assert "Overfit: best validation loss at the first epoch" in text and "trimmed frames" in text
    assert len(list((tmp_path / "r_files").glob("*.png"))) == 4        # 2 utterances of each run
    tree = ast.parse(Path(evaluate.__file__).read_text(encoding="utf-8"))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert "app.jobs.report" not in imported
