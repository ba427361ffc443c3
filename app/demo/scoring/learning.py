"""Demo step `learning`: train a small speaker BLSTM and a CVAE on the demo corpus and score both on the
held-out test split."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from app.jobs.base import JobContext
from geometry.errors import InputError

# Small, fast settings per demo size. The demo corpora hold a few hundred training windows (under a minute of
# speech), so batches are small (enough updates per epoch), every window is used, and early stopping on
# validation picks the epoch; the speaker BLSTM keeps the thesis' 3 x 32 (a 16-16 one was no more robust).
DEMO_SETTINGS: dict[str, dict[str, Any]] = {
    "tiny": {"epochs": 8, "window": 59, "batch_size": 16, "max_windows": 768, "val_stride": 4, "patience": 4},
    "demo": {"epochs": 40, "window": 89, "batch_size": 16, "max_windows": None, "val_stride": 2, "patience": 5},
    "full": {"epochs": 40, "window": 129, "max_windows": None, "val_stride": 4, "patience": 10},
}
# Patience 5 on the demo, as the thesis (§4.2.5): with 12 the demo's BLSTM reached its best validation loss at
# epoch 1 (1.53) and then ran 12 more epochs (about 5 minutes) that never improved on it while validation loss
# rose and training loss fell, so any patience keeps the same epoch-1 weights and the same scores; 5 stops 7
# epochs sooner. The run's summary.json carries the overfit flag (learning.train.overfit_flag) either way.
MIN_TEST_PER_SUBJECT = 6  # fewer held-out speaker utterances per subject than this: one model for all subjects


def _demo_subject(corpus: str | Path) -> str:
    """The subject to train the demo's speaker model on.

    The thesis trains one model per subject; that needs a subject with speaker utterances in train and val and
    at least MIN_TEST_PER_SUBJECT in test. A demo corpus is usually smaller, so both subjects are pooled into
    one model ("all"), which keeps every held-out speaker utterance in the test.
    """
    from learning.corpus_reader import Corpus
    from learning.train import ALL_SUBJECTS

    with Corpus(corpus) as c:
        for subject in [*c.subjects(), ALL_SUBJECTS]:
            who = None if subject == ALL_SUBJECTS else subject
            try:
                uids = {s: c.select(s, role="speaker", subject=who) for s in ("train", "val", "test")}
            except InputError:
                continue
            if subject != ALL_SUBJECTS and len(uids["test"]) < MIN_TEST_PER_SUBJECT:
                continue
            return subject
    raise InputError("no speaker utterances in each of train, val and test", path=corpus,
                     hint="build a larger demo (--size demo)")


def _train(ctx: JobContext, project: Any, corpus: str | Path, model: str, out: Path, subject: str | None,
           options: dict[str, Any]) -> dict[str, Any]:
    """Train one demo run through the train stage (its record makes the Stages tree say "done"); the summary.

    The project's own corpus is named by None, as the pipeline's train stage names it, so the record's inputs
    fingerprint the same file."""
    from app.jobs import train
    from app.jobs.corpus import corpus_file
    from app.jobs.stage import execute

    own = Path(corpus).resolve() == Path(corpus_file(project)).resolve()
    st = train.Settings(model=model, subject=subject, run=out.name, out=None if out.parent.resolve() == (
        Path(project.root) / train.RUNS).resolve() else str(out), corpus=None if own else str(corpus),
        extra=options)
    return execute("train", ctx, project, st).summary


def demo_step(project: Any, ctx: JobContext, state: dict[str, Any]) -> dict[str, float] | None:
    """Train a small speaker BLSTM and a CVAE on the demo corpus; score both on the held-out test split."""
    import torch

    from learning.predict import load_run, predict_corpus

    corpus = state.get("corpus")
    if not corpus or not Path(corpus).exists():
        return None
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    opts = dict(DEMO_SETTINGS.get(state.get("size", "demo"), DEMO_SETTINGS["demo"]))
    seed = int(state.get("seed", 0))
    root = Path(project.root) / "models" / "runs"
    runs = {"blstm": root / "demo-blstm", "cvae": root / "demo-cvae"}
    try:
        subject = _demo_subject(corpus)
    except InputError as e:                     # e.g. the tiny demo: one utterance per split
        ctx.event(stage="learning", skipped=str(e))
        return None
    opts.update(pad=True)   # an utterance shorter than the window is one window, its tail masked out
    blstm = _train(ctx.sub(0.0, 0.5), project, corpus, "blstm", runs["blstm"], subject,
                   {**opts, "seed": seed, "schedule": "early"})
    # KL warm-up, free bits and energy-score checkpoint choice are the kind's defaults; after the warm-up the CVAE
    # overfits the demo's few hundred windows while its validation score stays flat, so it stops 3 epochs on
    # (patience 12: best epoch 25, per-sample RMSE 3.60 deg; patience 3: epoch 13, 3.42 vs the null's 3.55)
    cvae_opts = {**opts, "hidden": [64, 32, 16], "patience": 3}
    _train(ctx.sub(0.5, 0.95), project, corpus, "cvae", runs["cvae"], None, {**cvae_opts, "seed": seed})
    state["runs"] = {k: str(v) for k, v in runs.items()}
    from learning.predict import evaluate

    scores = evaluate(load_run(runs["blstm"]), corpus, "test")
    cv = load_run(runs["cvae"])
    one = next(iter(predict_corpus(cv, corpus, "test", samples=100).values()))
    spread = float(np.std(one["pred"][..., :3], axis=0).mean())
    ctx.report(1.0, "learning scored")
    return {"blstm_rmse_deg": scores["rmse_deg"], "blstm_pooled_cca": scores["pooled_cca"],
            "mean_pose_rmse_deg": scores["mean_pose_rmse_deg"],
            "mean_pose_pooled_cca": scores["mean_pose_pooled_cca"], "cvae_first_utterance_sample_std_deg": spread,
            "blstm_best_epoch": int(blstm["best_epoch"]), "blstm_learns": "overfit" not in blstm,
            "blstm_overfit": (blstm.get("overfit") or {}).get("reason", "no")}
