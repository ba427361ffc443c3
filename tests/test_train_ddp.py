"""2-process CPU DistributedDataParallel (torchrun, gloo) through `headpose train --nproc 2`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from test_train_fixture import make_corpus

from learning.train import make_config, train

torch.set_num_threads(1)
ARGS = ["--window", "40", "--hidden", "16,16", "--max-windows", "512", "--val-stride", "4", "--threads", "1",
        "--epochs", "4", "--schedule", "early"]


def test_two_process_ddp_matches_one_process_curve(tmp_path):
    corpus = make_corpus(tmp_path / "c.h5")
    one = train(make_config(corpus, "blstm", window=40, hidden=[16, 16], max_windows=512, val_stride=4,
                            threads=1, epochs=4, schedule="early"), tmp_path / "one")
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}
    out = tmp_path / "ddp"
    proc = subprocess.run([sys.executable, "-m", "app.cli", "train", str(corpus), "--model", "blstm", "--out",
                           str(out), "--nproc", "2", "--json", *ARGS], env=env, cwd=root, capture_output=True,
                          text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    ddp = json.loads(proc.stdout.strip().splitlines()[-1])
    assert ddp["world"] == 2 and one["world"] == 1
    a = np.array([h["val_loss"] for h in one["history"]])
    b = np.array([h["val_loss"] for h in ddp["history"]])
    assert len(a) == len(b) == 4
    assert np.all(np.diff(b) < 0) == np.all(np.diff(a) < 0)          # same shape: both fall epoch by epoch
    assert np.corrcoef(a, b)[0, 1] > 0.98
    assert np.max(np.abs(a - b) / a) < 0.1
    assert (out / "best.pt").exists() and (out / "metrics.jsonl").exists()


def _fake_torchrun(rc: int, write_summary: bool):
    """A stand-in for the torchrun launch: writes (or not) the run's summary.json, then exits with `rc`."""
    def run(cmd, **kw):
        out = Path(cmd[cmd.index("--out") + 1])
        if write_summary:
            (out / "summary.json").write_text(json.dumps({"world": 2, "best_epoch": 3}), encoding="utf-8")
        return subprocess.CompletedProcess(cmd, rc, "", "terminate called without an active exception\n")
    return run


def test_rank_lost_after_the_run_finished_keeps_the_run(tmp_path, monkeypatch):
    """A rank that aborts in teardown after rank 0 wrote summary.json leaves a complete run: the job returns it
    and keeps the ranks' output in torchrun.log; an earlier launch's summary never counts, and is kept."""
    from app.jobs import train as train_job_mod
    from app.jobs.base import JobContext
    from geometry.errors import InputError

    corpus = make_corpus(tmp_path / "c.h5")
    out = tmp_path / "run"
    monkeypatch.setattr(train_job_mod.subprocess, "run", _fake_torchrun(-6, True))
    got = train_job_mod.train_job(JobContext(), corpus, "blstm", out, nproc=2, epochs=1)
    assert got == {"world": 2, "best_epoch": 3}
    assert "terminate called" in (out / "torchrun.log").read_text(encoding="utf-8")

    monkeypatch.setattr(train_job_mod.subprocess, "run", _fake_torchrun(-6, False))   # summary above is stale
    kept = (out / "summary.json").read_bytes()
    try:
        train_job_mod.train_job(JobContext(), corpus, "blstm", out, nproc=2, epochs=1)
    except InputError as e:
        assert "torchrun.log" in str(e) and "distributed training failed" in str(e)
    else:
        raise AssertionError("a launch that never finished was accepted")
    assert (out / "summary.json").read_bytes() == kept          # the earlier run's summary is left as it was


def test_a_missing_corpus_is_refused_before_any_rank_starts(tmp_path, monkeypatch):
    """`--nproc 2` on a wrong corpus path: the one-process message, no launch, no run folder."""
    from app.jobs import train as train_job_mod
    from app.jobs.base import JobContext
    from geometry.errors import InputError

    monkeypatch.setattr(train_job_mod.subprocess, "run", _fake_torchrun(0, True))
    try:
        train_job_mod.train_job(JobContext(), tmp_path / "nope.h5", "blstm", tmp_path / "run", nproc=2)
    except InputError as e:
        assert "corpus file not found" in str(e) and "nope.h5" in str(e)
    else:
        raise AssertionError("a missing corpus was launched")
    assert not (tmp_path / "run").exists()
