"""Training as a project job (CLI, GUI and demo share it) and the demo step scoring `scores.learning`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from geometry.errors import InputError

RUNS = Path("models") / "runs"

# Small, fast settings per demo size. The demo corpora hold a few hundred training windows (under a minute of
# speech), so batches are small (enough updates per epoch), every window is used, and early stopping on
# validation picks the epoch; the speaker BLSTM keeps the thesis' 3 x 32 (a 16-16 one was no more robust).
DEMO_SETTINGS: dict[str, dict[str, Any]] = {
    "tiny": {"epochs": 8, "window": 59, "batch_size": 16, "max_windows": 768, "val_stride": 4, "patience": 4},
    "demo": {"epochs": 40, "window": 89, "batch_size": 16, "max_windows": None, "val_stride": 2, "patience": 12},
    "full": {"epochs": 40, "window": 129, "max_windows": None, "val_stride": 4, "patience": 10},
}
MIN_TEST_PER_SUBJECT = 6  # fewer held-out speaker utterances per subject than this: one model for all subjects


@dataclass
class Settings(StageSettings):
    """project.toml [stages.training]: the model kind, the subject ('all' pools every subject; None: the
    corpus' first), the run folder's name under models/runs (or `out`, a folder anywhere), the corpus (None:
    the project's), torchrun processes; every other key (epochs, hidden, window, ...) goes to
    learning.train.make_config through `extra`."""

    TABLE: ClassVar[str] = "training"
    model: str = "blstm"
    subject: str | None = "all"
    run: str = "pipeline-blstm"
    out: str | None = None
    corpus: str | None = None
    nproc: int = 1


@dataclass
class Result(StageResult):
    """The run folder trained and its summary (best epoch and validation loss, stop reason, ...)."""

    run_dir: str = ""
    summary: dict[str, Any] = field(default_factory=dict)


def run(ctx: JobContext, project: Any, settings: Settings | None = None) -> Result:
    """The stage contract: train (or resume) one model on the corpus; project None trains standalone from
    settings.corpus into settings.out."""
    st = settings if settings is not None else Settings.for_project(project)
    if st.corpus is not None:
        corpus = Path(st.corpus)
    else:
        from app.jobs.corpus import corpus_file

        corpus = corpus_file(project)
    out = Path(st.out) if st.out else Path(project.root) / RUNS / st.run
    options = {**st.extra, **({"subject": st.subject} if st.subject is not None else {})}
    summary = train_job(ctx, corpus, st.model, out, nproc=st.nproc, **options)
    return save_record(project, "train", Result(run_dir=str(out), summary=summary))


def load(project: Any) -> Result | None:
    """The last run trained through the stage (None when none, or its folder is gone)."""
    res = read_record(project, "train", Result)
    return res if res is not None and Path(res.run_dir).is_dir() else None


def runs(project: Any) -> dict[str, str]:
    """Every trained run of the project (models/runs/<name> with a config.json), by name."""
    return {p.parent.name: str(p.parent) for p in sorted((Path(project.root) / RUNS).glob("*/config.json"))}


def train_job(ctx: JobContext, corpus: str | Path, model: str, out: str | Path, *, nproc: int = 1,
              **options: Any) -> dict[str, Any]:
    """Train one model (resuming `out` if it holds a checkpoint); returns the run summary."""
    from learning.train import make_config, train

    cfg = make_config(corpus, model, **options)
    out = Path(out)
    if nproc <= 1:
        return train(cfg, out, ctx)
    return _train_distributed(ctx, cfg, out, nproc)


def _train_distributed(ctx: JobContext, cfg: dict[str, Any], out: Path, nproc: int) -> dict[str, Any]:
    """Launch `nproc` ranks through torchrun (gloo on CPU, nccl on GPUs) and wait for them."""
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "launch_config.json"
    cfg_path.write_text(json.dumps(cfg, indent=2), encoding="utf-8")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
           "-m", "learning.train", "--config", str(cfg_path), "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    ctx.report(0.0, f"torchrun: {nproc} processes")
    proc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if "headpose: error:" in ln]
        msg = lines[0].split("headpose: error:", 1)[1].strip() if lines else proc.stderr.strip()[-400:]
        raise InputError(f"distributed training failed: {msg}", path=out,
                         hint="check the options; run with --nproc 1 to see the full error")
    ctx.report(1.0, "done")
    return json.loads((out / "summary.json").read_text(encoding="utf-8"))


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
    blstm = train_job(ctx.sub(0.0, 0.5), corpus, "blstm", runs["blstm"], seed=seed, schedule="early",
                      subject=subject, **opts)
    # KL warm-up, free bits and energy-score checkpoint choice are the kind's defaults; after the warm-up the CVAE
    # overfits the demo's few hundred windows while its validation score stays flat, so it stops 3 epochs on
    # (patience 12: best epoch 25, per-sample RMSE 3.60 deg; patience 3: epoch 13, 3.42 vs the null's 3.55)
    cvae_opts = {**opts, "hidden": [64, 32, 16], "patience": 3}
    train_job(ctx.sub(0.5, 0.95), corpus, "cvae", runs["cvae"], seed=seed, **cvae_opts)
    state["runs"] = {k: str(v) for k, v in runs.items()}
    from learning.predict import evaluate

    scores = evaluate(load_run(runs["blstm"]), corpus, "test")
    cv = load_run(runs["cvae"])
    one = next(iter(predict_corpus(cv, corpus, "test", samples=100).values()))
    spread = float(np.std(one["pred"][..., :3], axis=0).mean())
    ctx.report(1.0, "learning scored")
    return {"blstm_rmse_deg": scores["rmse_deg"], "blstm_pooled_cca": scores["pooled_cca"],
            "mean_pose_rmse_deg": scores["mean_pose_rmse_deg"],
            "mean_pose_pooled_cca": scores["mean_pose_pooled_cca"], "cvae_sample_std_deg": spread,
            "blstm_best_epoch": float(blstm["best_epoch"])}
