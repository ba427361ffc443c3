"""One training loop for every model kind: seeded, checkpointed every epoch (and every k batches), resumable
after a kill, early stopping or the thesis schedule (reload best, lr / 10 down to 1e-5), DDP when launched by
torchrun. A run directory holds config.json, metrics.jsonl, last.pt (resume), best.pt (best validation).

Checkpoints hold only tensors and plain values and are read with torch.load(weights_only=True).
Dropout noise is re-seeded from (seed, phase, epoch, batch, rank) at every batch, so a resumed run replays
exactly the batches an uninterrupted one would have seen.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from geometry.errors import InputError
from learning.corpus_reader import Corpus
from learning.models import registry
from learning.windows import DEFAULT_STEPS, Scaler, StreamSel, WindowSet, build_windows, scaler_for

CHECKPOINT_FORMAT = "headpose-checkpoint/1"

DEFAULTS: dict[str, Any] = {
    "subject": None, "features": None, "window": DEFAULT_STEPS, "pad": False, "batch_size": 64,
    "epochs": 100, "lr": 1e-3, "patience": 10, "min_lr": 1e-5, "dropout": 0.5, "schedule": None,
    "optimizer": None, "seed": 0, "max_windows": None, "val_stride": 1, "checkpoint_every": 0,
    "kl_weight": 1.0, "kl_warmup_epochs": 0, "pretrain_epochs": None, "hidden": None, "decoder": None,
    "latent": 6, "fork": None, "device": "auto", "threads": None,
}


class Progress(Protocol):
    """What the loop needs from a job context (app.jobs.base.JobContext fits)."""

    def report(self, fraction: float, message: str = "") -> None: ...

    def check(self) -> None: ...


class _Quiet:
    """A progress sink that does nothing."""

    def report(self, fraction: float, message: str = "") -> None:
        """Drop the report."""

    def check(self) -> None:
        """Never cancelled."""


# -- configuration ---------------------------------------------------------------------------------

def make_config(corpus: str | Path, model: str, **overrides: Any) -> dict[str, Any]:
    """A complete run config: thesis defaults, the model kind's defaults, then the overrides."""
    k = registry.kind(model)
    unknown = set(overrides) - set(DEFAULTS)
    if unknown:
        raise InputError(f"unknown training options {sorted(unknown)}", hint=f"known: {', '.join(DEFAULTS)}")
    cfg = {**DEFAULTS, **{key: v for key, v in overrides.items() if v is not None}}
    cfg.update(corpus=str(Path(corpus).resolve()), model=model)
    cfg["features"] = cfg["features"] or k.features[0]
    if cfg["features"] not in k.features:
        raise InputError(f"model '{model}' reads {' or '.join(k.features)}, not '{cfg['features']}'",
                         hint="pick --features from those")
    cfg["schedule"] = cfg["schedule"] or k.schedule
    cfg["optimizer"] = cfg["optimizer"] or k.optimizer
    cfg["hidden"] = list(cfg["hidden"] or k.hidden)
    if k.arch == "joint" and cfg["pretrain_epochs"] is None:
        cfg["pretrain_epochs"] = cfg["epochs"]
    if not 29 <= int(cfg["window"]) <= 129:
        raise InputError(f"window {cfg['window']} outside [29, 129] steps", hint="the thesis used 129")
    return cfg


def selections(cfg: dict[str, Any]) -> tuple[list[StreamSel], list[StreamSel]]:
    """(input, target) stream selections of a config."""
    k = registry.kind(cfg["model"])
    return [StreamSel(cfg["features"])], list(k.targets)


ALL_SUBJECTS = "all"


def data_filter(cfg: dict[str, Any], corpus: Corpus) -> tuple[str, str | None]:
    """(role, subject) of the utterances a config trains on; per-subject models default to the first subject.

    subject "all" pools every subject into one model (for corpora too small for one model per subject).
    """
    k = registry.kind(cfg["model"])
    subject = cfg.get("subject")
    if subject == ALL_SUBJECTS:
        return k.role, None
    if k.per_subject and subject is None:
        subject = corpus.subjects()[0]
        cfg["subject"] = subject
    if subject is not None and subject not in corpus.subjects():
        raise InputError(f"subject '{subject}' is not in the corpus", path=corpus.path,
                         hint=f"subjects: {', '.join(corpus.subjects())}, or '{ALL_SUBJECTS}' for one pooled model")
    return k.role, subject


def target_widths(cfg: dict[str, Any], corpus: Corpus) -> list[int]:
    """Width of each target selection."""
    return [len(s.columns) if s.columns else corpus.width(s.stream) for s in selections(cfg)[1]]


# -- distributed -----------------------------------------------------------------------------------

def _dist() -> tuple[int, int]:
    """(rank, world size); initialises the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
    return dist.get_rank(), dist.get_world_size()


def _allreduce(values: list[float], world: int, device: torch.device) -> list[float]:
    """Sum a few floats over all ranks."""
    if world <= 1:
        return values
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return t.tolist()


def _device(cfg: dict[str, Any], rank: int) -> torch.device:
    """CUDA when present (one GPU per rank), else CPU."""
    want = cfg.get("device", "auto")
    if want == "cpu" or (want == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)) % max(torch.cuda.device_count(), 1))
    torch.cuda.set_device(dev)
    return dev


# -- losses ----------------------------------------------------------------------------------------

def masked_mse(pred: torch.Tensor, y: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(sum of squared errors over valid steps, number of valid elements)."""
    m = mask[..., None].to(pred.dtype)
    return ((pred - y) ** 2 * m).sum(), m.sum() * pred.shape[-1]


class Objective:
    """Loss of one model kind in one phase: MSE (+ weighted KL for the CVAE; PCA part only in pre-training)."""

    def __init__(self, cfg: dict[str, Any], widths: list[int], phase: str) -> None:
        self.arch = registry.kind(cfg["model"]).arch
        self.widths, self.phase, self.cfg = widths, phase, cfg

    def kl_beta(self, epoch: int) -> float:
        """KL weight with optional linear warm-up over the first epochs."""
        w = float(self.cfg["kl_weight"])
        warm = int(self.cfg["kl_warmup_epochs"])
        return w * min(1.0, (epoch + 1) / warm) if warm > 0 else w

    def __call__(self, model: nn.Module, x: torch.Tensor, y: torch.Tensor, mask: torch.Tensor,
                 epoch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(loss sum, element count) for a batch; loss = sum / count."""
        if self.arch == "cvae":
            pred, mu, logvar = model(x, y)
            sse, n = masked_mse(pred, y, mask)
            from learning.models.cvae import kl_divergence

            per_elem = mask.sum(dim=1).clamp(min=1) * y.shape[-1]
            kl = (kl_divergence(mu, logvar) / per_elem).sum() * (n / mask.shape[0])
            return sse + self.kl_beta(epoch) * kl, n
        pred = model(x)
        if self.arch == "joint":
            p = self.widths[0]
            sse_a, n_a = masked_mse(pred[..., :p], y[..., :p], mask)
            if self.phase == "pca":
                return sse_a, n_a
            sse_b, n_b = masked_mse(pred[..., p:], y[..., p:], mask)
            return sse_a + sse_b * (n_a / n_b), n_a       # mean PCA MSE + mean pose MSE, as one sum
        return masked_mse(pred, y, mask)


# -- checkpoints -----------------------------------------------------------------------------------

def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write atomically (temp file + rename), so a kill never leaves a half-written checkpoint."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint without executing code: anything but tensors and plain values is refused."""
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint not found", path=path, hint="train a model first (`headpose train`)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, AttributeError, EOFError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"refused: not a plain weights file ({first[:160]})", path=path,
                         hint="only checkpoints written by `headpose train` are loaded; retrain or re-export") \
            from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise InputError("not a head-pose checkpoint", path=path, hint="pass a run folder from `headpose train`")
    return data


def _scalers_payload(xs: Scaler, ys: Scaler) -> dict[str, Any]:
    """Scalers as tensors for a checkpoint."""
    return {side: {"mean": torch.from_numpy(s.mean.copy()), "std": torch.from_numpy(s.std.copy())}
            for side, s in (("x", xs), ("y", ys))}


def scalers_from(payload: dict[str, Any]) -> tuple[Scaler, Scaler]:
    """Inverse of _scalers_payload."""
    s = payload["scalers"]
    return tuple(Scaler(s[k]["mean"].numpy(), s[k]["std"].numpy()) for k in ("x", "y"))  # type: ignore


# -- the loop --------------------------------------------------------------------------------------

def _batch_seed(seed: int, phase: int, epoch: int, batch: int, rank: int) -> int:
    """Seed for one batch's dropout / latent noise."""
    return int(np.random.SeedSequence([seed, phase, epoch, batch, rank]).generate_state(1)[0])


def _make_optimizer(cfg: dict[str, Any], model: nn.Module, lr: float) -> torch.optim.Optimizer:
    """RMSprop (Keras defaults: rho 0.9, eps 1e-7) or Adam (β 0.9/0.999, eps 1e-8)."""
    if cfg["optimizer"] == "adam":
        return torch.optim.Adam(model.parameters(), lr=lr, betas=(0.9, 0.999), eps=1e-8)
    if cfg["optimizer"] == "rmsprop":
        return torch.optim.RMSprop(model.parameters(), lr=lr, alpha=0.9, eps=1e-7)
    raise InputError(f"unknown optimizer '{cfg['optimizer']}'", hint="adam or rmsprop")


def _truncate_lines(path: Path, keep: int) -> None:
    """Keep the first `keep` lines of a log (drop records written after the checkpoint we resume from)."""
    if not path.exists():
        return
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)[:keep]
    path.write_text("".join(lines), encoding="utf-8")


class _Log:
    """metrics.jsonl writer (rank 0 only) counting its lines so a resume can truncate."""

    def __init__(self, path: Path, enabled: bool, lines: int) -> None:
        self.path, self.enabled, self.lines = path, enabled, lines

    def __call__(self, **record: Any) -> None:
        if not self.enabled:
            return
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps({"time": time.time(), **record}) + "\n")
        self.lines += 1


def _evaluate(model: nn.Module, objective: Objective, ws: WindowSet, cfg: dict[str, Any], epoch: int,
              rank: int, world: int, device: torch.device) -> float:
    """Mean validation loss over every val_stride-th window (sharded over ranks)."""
    model.eval()
    idx = np.arange(0, len(ws), max(int(cfg["val_stride"]), 1))[rank::world]
    tot, cnt = 0.0, 0.0
    bs = int(cfg["batch_size"])
    with torch.no_grad():
        for b in range(0, len(idx), bs):
            x, y, m = (t.to(device) for t in ws.batch(idx[b:b + bs]))
            s, n = objective(model, x, y, m, epoch)
            tot += float(s)
            cnt += float(n)
    tot, cnt = _allreduce([tot, cnt], world, device)
    model.train()
    return tot / max(cnt, 1.0)


def train(cfg: dict[str, Any], run_dir: str | Path, ctx: Progress | None = None,
          on_epoch: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Train (or resume) the run in `run_dir`; returns the summary also written to summary.json."""
    ctx = ctx or _Quiet()
    run_dir = Path(run_dir)
    rank, world = _dist()
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    device = _device(cfg, rank)
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
    last = run_dir / "last.pt"
    ckpt = load_checkpoint(last) if last.exists() else None
    if ckpt is not None:
        saved = json.loads(ckpt["config_json"])
        free = ("epochs", "threads", "device", "target_widths")
        changed = {k for k in saved if k not in free and cfg.get(k) is not None and saved.get(k) != cfg.get(k)}
        if changed:
            raise InputError(f"run folder was started with different settings ({sorted(changed)})",
                             path=run_dir, hint="resume with the same options or use a new --out folder")
        cfg = {**saved, "epochs": cfg["epochs"], "threads": cfg.get("threads"), "device": cfg.get("device")}
    with Corpus(cfg["corpus"]) as corpus:
        role, subject = data_filter(cfg, corpus)
        inputs, targets = selections(cfg)
        xs, ys = scaler_for(corpus, inputs), scaler_for(corpus, targets)
        n, pad = int(cfg["window"]), bool(cfg["pad"])
        train_ws = build_windows(corpus, corpus.select("train", role=role, subject=subject), inputs, targets,
                                 xs, ys, n=n, pad=pad)
        val_ws = build_windows(corpus, corpus.select("val", role=role, subject=subject), inputs, targets,
                               xs, ys, n=n, pad=pad)
        widths = target_widths(cfg, corpus)
    cfg["target_widths"] = widths
    if rank == 0:
        (run_dir / "config.json").write_text(json.dumps(cfg, indent=2), encoding="utf-8")

    torch.manual_seed(int(cfg["seed"]))
    model = registry.build(cfg, train_ws.x.shape[1], widths).to(device)
    phases = ["pca", "both"] if registry.kind(cfg["model"]).arch == "joint" else ["main"]
    state = {"phase": 0, "epoch": 0, "batch": 0, "lr": float(cfg["lr"]), "best": math.inf, "best_epoch": -1,
             "bad": 0, "loss_sum": 0.0, "loss_cnt": 0.0, "history": [], "stop": ""}
    opt = _make_optimizer(cfg, model, state["lr"])
    log_path = run_dir / "metrics.jsonl"
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        state.update(ckpt["state"])
        opt = _make_optimizer(cfg, model, state["lr"])
        opt.load_state_dict(ckpt["optimizer"])
        torch.set_rng_state(ckpt["rng_torch"])
        if rank == 0:
            _truncate_lines(log_path, int(ckpt["metrics_lines"]))
    elif rank == 0 and log_path.exists():
        log_path.unlink()
    log = _Log(log_path, rank == 0, int(ckpt["metrics_lines"]) if ckpt is not None else 0)
    if ckpt is None:
        log(event="start", config=cfg, train_windows=len(train_ws), val_windows=len(val_ws), world=world,
            device=str(device))
    else:
        log(event="resume", phase=phases[state["phase"]], epoch=state["epoch"], batch=state["batch"])

    net: nn.Module = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP

        net = DDP(model, device_ids=[device.index] if device.type == "cuda" else None,
                  find_unused_parameters=registry.kind(cfg["model"]).arch == "joint")

    def checkpoint(kind_: str) -> None:
        """Save last.pt (resume point) on rank 0."""
        if rank != 0:
            return
        save_checkpoint(last, {"format": CHECKPOINT_FORMAT, "config_json": json.dumps(cfg),
                               "model": model.state_dict(), "optimizer": opt.state_dict(),
                               "rng_torch": torch.get_rng_state(), "state": dict(state),
                               "metrics_lines": log.lines + 1, "scalers": _scalers_payload(xs, ys)})
        log(event="checkpoint", kind=kind_, phase=phases[state["phase"]], epoch=state["epoch"],
            batch=state["batch"])       # logged once saved: a reader seeing it can rely on the file

    def save_best(name: str) -> None:
        """Save the best weights with config and scalers on rank 0."""
        if rank == 0:
            save_checkpoint(run_dir / name, {"format": CHECKPOINT_FORMAT, "config_json": json.dumps(cfg),
                                             "model": model.state_dict(), "scalers": _scalers_payload(xs, ys),
                                             "epoch": state["best_epoch"], "val_loss": state["best"],
                                             "phase": phases[state["phase"]]})

    bs = int(cfg["batch_size"])
    limit = int(cfg["max_windows"]) if cfg.get("max_windows") else None
    seed = int(cfg["seed"])
    model.train()
    while state["phase"] < len(phases):
        phase = phases[state["phase"]]
        objective = Objective(cfg, widths, phase)
        best_name = "pretrain_best.pt" if phase == "pca" else "best.pt"
        max_epochs = int(cfg["pretrain_epochs"] if phase == "pca" else cfg["epochs"])
        while not state["stop"] and state["epoch"] < max_epochs:
            epoch = state["epoch"]
            t0 = time.monotonic()
            order = train_ws.order(seed + 7919 * state["phase"], epoch, limit)
            n_batches = max(math.ceil(len(order) / bs), 1)
            while state["batch"] < n_batches:
                ctx.check()
                b = state["batch"]
                idx = order[b * bs:(b + 1) * bs][rank::world]
                torch.manual_seed(_batch_seed(seed, state["phase"], epoch, b, rank))
                x, y, m = (t.to(device) for t in train_ws.batch(idx))
                opt.zero_grad(set_to_none=True)
                s, cnt = objective(net, x, y, m, epoch)
                (s / cnt).backward()
                opt.step()
                tot, c = _allreduce([float(s.detach()), float(cnt)], world, device)
                state["loss_sum"] += tot
                state["loss_cnt"] += c
                state["batch"] = b + 1
                done = (epoch + (b + 1) / n_batches) / max(max_epochs, 1)
                ctx.report(done, f"{phase} epoch {epoch + 1}/{max_epochs} batch {b + 1}/{n_batches} "
                                 f"loss {state['loss_sum'] / max(state['loss_cnt'], 1):.4f}")
                every = int(cfg["checkpoint_every"])
                if every and (b + 1) % every == 0 and b + 1 < n_batches:
                    checkpoint("batch")
            train_loss = state["loss_sum"] / max(state["loss_cnt"], 1.0)
            val_loss = _evaluate(net, objective, val_ws, cfg, epoch, rank, world, device)
            if not (math.isfinite(val_loss) and math.isfinite(train_loss)):
                raise InputError(f"training diverged: loss is {train_loss} (train) / {val_loss} (validation) "
                                 f"at epoch {epoch + 1}", path=run_dir,
                                 hint="check the corpus for missing values, or lower the learning rate")
            record = {"phase": phase, "epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss,
                      "lr": state["lr"], "epoch_time_s": time.monotonic() - t0, "lr_step": False}
            if val_loss < state["best"] - 1e-12:
                state.update(best=val_loss, best_epoch=epoch + 1, bad=0)
                save_best(best_name)
                record["best"] = True
            else:
                state["bad"] += 1
            if state["bad"] >= int(cfg["patience"]):
                if cfg["schedule"] == "thesis" and state["lr"] / 10 >= float(cfg["min_lr"]) * (1 - 1e-9):
                    best_w = _best_weights(run_dir / best_name, rank, world)
                    model.load_state_dict(best_w)
                    state.update(lr=state["lr"] / 10, bad=0)
                    for g in opt.param_groups:
                        g["lr"] = state["lr"]
                    record["lr_step"] = True
                else:
                    state["stop"] = "patience"
            state["history"].append({k: record[k] for k in ("epoch", "train_loss", "val_loss", "lr")})
            state.update(epoch=epoch + 1, batch=0, loss_sum=0.0, loss_cnt=0.0)
            log(event="epoch", **record)
            if on_epoch is not None and rank == 0:
                on_epoch(record)
            checkpoint("epoch")
        if phase == "pca":
            model.load_state_dict(_best_weights(run_dir / best_name, rank, world))
            state.update(phase=state["phase"] + 1, epoch=0, batch=0, lr=float(cfg["lr"]), best=math.inf,
                         best_epoch=-1, bad=0, stop="", history=[])
            opt = _make_optimizer(cfg, model, state["lr"])
            checkpoint("phase")
        else:
            state["phase"] += 1
    summary = {"run_dir": str(run_dir), "model": cfg["model"], "subject": cfg.get("subject"),
               "best_val_loss": state["best"], "best_epoch": state["best_epoch"],
               "epochs_run": len(state["history"]), "stop_reason": state["stop"] or "epochs",
               "history": state["history"], "world": world}
    if rank == 0:
        log(event="done", best_val_loss=state["best"], best_epoch=state["best_epoch"],
            stop_reason=summary["stop_reason"])
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    ctx.report(1.0, f"best val loss {state['best']:.4f} at epoch {state['best_epoch']}")
    return summary


def _best_weights(path: Path, rank: int, world: int) -> dict[str, torch.Tensor]:
    """Best weights from disk (ranks wait until rank 0 has written them)."""
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    return load_checkpoint(path)["model"]


# -- torchrun entry point --------------------------------------------------------------------------

class _StderrProgress:
    """Rank-0 progress lines on stderr for a torchrun worker."""

    def __init__(self) -> None:
        self._last = 0.0

    def report(self, fraction: float, message: str = "") -> None:
        """Print at most twice a second."""
        now = time.monotonic()
        if now - self._last > 0.5 or fraction >= 1.0:
            self._last = now
            print(f"[{100 * fraction:5.1f}%] {message}", file=sys.stderr, flush=True)

    def check(self) -> None:
        """Never cancelled (kill the process; the run resumes)."""


def main(argv: list[str] | None = None) -> int:
    """`python -m learning.train --config CONFIG.json --out RUN_DIR` (what `headpose train --nproc N` launches)."""
    p = argparse.ArgumentParser(description="training worker (one rank of torchrun)")
    p.add_argument("--config", required=True)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    cfg = json.loads(Path(a.config).read_text(encoding="utf-8"))
    rank, world = _dist()
    try:
        train(cfg, a.out, _StderrProgress() if rank == 0 else None)
    except InputError as e:
        print(f"headpose: error: {e}", file=sys.stderr)
        return 1
    finally:
        if world > 1:
            import torch.distributed as dist

            dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
