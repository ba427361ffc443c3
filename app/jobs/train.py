"""Training as a project job (CLI, GUI and the demo step app/demo/scoring/learning.py share it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from geometry.errors import InputError

RUNS = Path("models") / "runs"


@dataclass
class Settings(StageSettings):
    """project.toml [stages.train]: the model kind, the subject ('all' pools every subject; None: the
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
    from learning.corpus_reader import Corpus

    with Corpus(cfg["corpus"]):     # a wrong corpus path: the one-process refusal, before any folder is made
        pass
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "launch_config.json"
    cfg_path.write_text(json.dumps(cfg, indent=2), encoding="utf-8")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
           "-m", "learning.train", "--config", str(cfg_path), "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    summary = out / "summary.json"
    before = _file_identity(summary)         # an earlier run's summary stays, but never counts for this launch
    ctx.report(0.0, f"torchrun: {nproc} processes")
    proc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    (out / "torchrun.log").write_text(proc.stderr, encoding="utf-8")
    if proc.returncode != 0 and _file_identity(summary) in (None, before):
        lines = [ln for ln in proc.stderr.splitlines() if "headpose: error:" in ln]
        msg = lines[0].split("headpose: error:", 1)[1].strip() if lines else proc.stderr.strip()[-400:]
        raise InputError(f"distributed training failed: {msg}", path=out,
                         hint=f"check the options; the ranks' output is in {out / 'torchrun.log'}, "
                              "or run with --nproc 1 to see the full error")
    # rank 0 writes summary.json after the last checkpoint: a rank lost after it leaves a complete run
    ctx.report(1.0, "done" if proc.returncode == 0 else f"done (a rank exited {proc.returncode} after the run "
                                                        f"finished; see {out / 'torchrun.log'})")
    return json.loads(summary.read_text(encoding="utf-8"))


def _file_identity(path: Path) -> tuple[int, int] | None:
    """(inode, mtime in ns) of a file, None when missing: summary.json is replaced atomically, so a new one differs."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns
