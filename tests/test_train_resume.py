"""SIGKILL mid-epoch, resume from last.pt: the same best validation loss as an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch
from test_train_fixture import make_corpus

from learning.train import load_checkpoint, make_config, train

torch.set_num_threads(1)
OPTS = dict(window=40, hidden=[16, 16], max_windows=512, val_stride=4, threads=1, batch_size=64, epochs=4,
            checkpoint_every=3, schedule="early")

CHILD = """
import json, sys, time, torch
from learning.train import train
torch.set_num_threads(1)
class Slow:
    def report(self, f, m=''): time.sleep(0.05)
    def check(self): pass
train(json.loads(sys.argv[1]), sys.argv[2], Slow())
"""


def _checkpoints(run: Path) -> list[dict]:
    """Checkpoint events logged so far."""
    path = run / "metrics.jsonl"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("event") == "checkpoint":
            out.append(rec)
    return out


def test_kill_mid_epoch_and_resume_matches_uninterrupted(tmp_path):
    corpus = make_corpus(tmp_path / "c.h5")
    cfg = make_config(corpus, "blstm", **OPTS)
    reference = train(dict(cfg), tmp_path / "ref")

    run = tmp_path / "killed"
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, json.dumps(cfg), str(run)], env=env, cwd=root)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if any(c["kind"] == "batch" and c["epoch"] >= 1 for c in _checkpoints(run)):
                break
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "summary.json").exists()
    state = load_checkpoint(run / "last.pt")["state"]
    assert state["batch"] > 0 and state["epoch"] >= 1        # resuming from the middle of an epoch

    resumed = train(dict(cfg), run)
    assert abs(resumed["best_val_loss"] - reference["best_val_loss"]) < 1e-6
    assert [h["val_loss"] for h in resumed["history"]] == [h["val_loss"] for h in reference["history"]]
    epochs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [e["epoch"] for e in epochs if e["event"] == "epoch"] == [1, 2, 3, 4]   # no duplicated records
