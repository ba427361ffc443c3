"""Training as a project job (CLI, GUI and the demo step app/demo/scoring/learning.py share it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from app.jobs.base import JobContext
from geometry.errors import InputError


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
