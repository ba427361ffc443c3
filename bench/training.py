"""Training throughput (windows/s) and peak memory for the BLSTM and CVAE at thesis sizes on CPU.

Memory check: an epoch over 10× the windows must peak within 10 % of the 1× epoch (windows are index views,
only a batch is ever copied). The peer is materialising every window as its own array, measured in the
same process on the same data: it grows with the window count, ours must not.

    .venv/bin/python bench/training.py [--batches 10] [--threads 2]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_train_fixture import make_corpus  # noqa: E402

from learning.corpus_reader import Corpus  # noqa: E402
from learning.models import registry  # noqa: E402
from learning.train import Objective, make_config  # noqa: E402
from learning.windows import StreamSel, build_windows, scaler_for  # noqa: E402


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def epoch(model, objective, ws, n_windows: int, batch: int) -> float:
    """Train over n_windows windows; returns seconds."""
    opt = torch.optim.RMSprop(model.parameters(), lr=1e-3, alpha=0.9, eps=1e-7)
    order = ws.order(0, 0, n_windows)
    t0 = time.perf_counter()
    for b in range(0, len(order), batch):
        x, y, m = ws.batch(order[b:b + batch])
        opt.zero_grad()
        s, n = objective(model, x, y, m, 0)
        (s / n).backward()
        opt.step()
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--batches", type=int, default=10, help="batches in the 1x epoch")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    tmp = Path(tempfile.mkdtemp())
    path = make_corpus(tmp / "bench.h5", n_utts=120, min_len=300, max_len=900)
    n1 = a.batches * a.batch_size
    with Corpus(path) as c:
        for name in ("blstm", "cvae"):
            cfg = make_config(path, name, window=129)
            k = registry.kind(name)
            ins, outs = [StreamSel("logfbank")], list(k.targets)
            ws = build_windows(c, c.select("train", role="speaker"), ins, outs, scaler_for(c, ins),
                               scaler_for(c, outs), n=129)
            widths = [3] if name == "blstm" else [6]
            torch.manual_seed(0)
            model = registry.build(cfg, 40, widths)
            obj = Objective(cfg, widths, "main")
            epoch(model, obj, ws, a.batch_size, a.batch_size)            # warm-up
            t1 = epoch(model, obj, ws, n1, a.batch_size)
            m1 = peak_rss_mb()
            t10 = epoch(model, obj, ws, min(10 * n1, len(ws)), a.batch_size)
            m10 = peak_rss_mb()
            print(f"{name:6s} thesis size: {n1 / t1:8.1f} windows/s (1x, {n1} windows), "
                  f"{min(10 * n1, len(ws)) / t10:8.1f} windows/s (10x); peak RSS 1x {m1:.0f} MiB, "
                  f"10x {m10:.0f} MiB, ratio {m10 / m1:.3f} ({'ok' if m10 <= 1.1 * m1 else 'FAIL'} ≤ 1.10)")
        base = peak_rss_mb()
        idx = ws.order(0, 0, 10 * n1)
        u, s = ws.locate(idx)
        copies = [ws.x[ws.offsets[uu] + ss: ws.offsets[uu] + ss + 129].copy() for uu, ss in zip(u, s, strict=True)]
        peer = peak_rss_mb()
        print(f"peer (materialised copies of {len(copies)} windows): +{peer - base:.0f} MiB peak; "
              f"dataset itself {ws.x.nbytes / 2**20:.1f} MiB for {len(ws)} windows")
        del copies
        print(f"windows in the corpus split: {len(ws)}; view index memory {ws.cum.nbytes / 1024:.1f} KiB")


if __name__ == "__main__":
    main()
