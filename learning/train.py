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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from capture.outputs import atomic_output
from geometry.errors import InputError
from learning.corpus_reader import Corpus
from learning.models import registry
from learning.windows import DEFAULT_STEPS, Scaler, StreamSel, WindowSet, build_windows, scaler_for

CHECKPOINT_FORMAT = "headpose-checkpoint/1"

DEFAULTS: dict[str, Any] = {
    "subject": None, "features": None, "window": DEFAULT_STEPS, "pad": False, "batch_size": 64,
    "epochs": 100, "lr": 1e-3, "patience": 10, "min_lr": 1e-5, "dropout": 0.5, "schedule": None,
    "optimizer": None, "seed": 0, "max_windows": None, "val_stride": 1, "checkpoint_every": 0,
    "kl_weight": 1.0, "kl_warmup_epochs": 0, "kl_free_bits": 0.0, "val_samples": 0, "pretrain_epochs": None,
    "hidden": None, "decoder": None, "latent": 6, "fork": None, "device": "auto", "threads": None,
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
    cfg = {**DEFAULTS, **k.defaults, **{key: v for key, v in overrides.items() if v is not None}}
    cfg.update(corpus=str(Path(corpus).resolve()), model=model)
    cfg["features"] = cfg["features"] or k.features[0]
    if cfg["features"] not in k.features and not _derived_ok(k.features, cfg["features"]):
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


def _derived_ok(kind_features: tuple[str, ...], name: str) -> bool:
    """A computed stream (learned:DIR, text, logfbank+text) in place of a speech input (features/derived.py)."""
    from learning.features.derived import accepted_by

    return accepted_by(kind_features, name)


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

    def kl_beta(self, epoch: int | None) -> float:
        """KL weight with optional linear warm-up (annealing from ~0) over the first epochs; None = full weight."""
        w = float(self.cfg["kl_weight"])
        warm = int(self.cfg.get("kl_warmup_epochs") or 0)
        return w * min(1.0, (epoch + 1) / warm) if warm > 0 and epoch is not None else w

    def kl_sum(self, mu: torch.Tensor, logvar: torch.Tensor, mask: torch.Tensor, width: int) -> torch.Tensor:
        """KL of a batch on the loss-sum scale (nats per window, summed over windows), with free bits.

        Each window's KL is rescaled to the batch's mean window size (a padded window's KL weighs per valid
        value what a full one's does). Free bits: each latent dimension costs at least `kl_free_bits` nats
        per window on average over the batch, so below that the KL has no pull and the encoder may use it.
        """
        from learning.models.cvae import kl_per_dim

        elems = mask.to(mu.dtype).sum(dim=1).clamp(min=1) * width           # valid values per window (B,)
        per_dim = kl_per_dim(mu, logvar) * (elems.mean() / elems)[:, None]  # (B, latent)
        floor = float(self.cfg.get("kl_free_bits") or 0.0) * mask.shape[0]
        return per_dim.sum(dim=0).clamp(min=floor).sum()

    def __call__(self, model: nn.Module, x: torch.Tensor, y: torch.Tensor, mask: torch.Tensor,
                 epoch: int | None) -> tuple[torch.Tensor, torch.Tensor]:
        """(loss sum, element count) for a batch; loss = sum / count."""
        if self.arch == "cvae":
            pred, mu, logvar = model(x, y)
            sse, n = masked_mse(pred, y, mask)
            return sse + self.kl_beta(epoch) * self.kl_sum(mu, logvar, mask, y.shape[-1]), n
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


def energy_score_sum(samples: torch.Tensor, y: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sum over windows of the energy score of K sampled trajectories (K, B, T, D) against the truth (B, T, D).

    ES = mean_k d(x_k, y) − ½ mean_{k≠l} d(x_k, x_l), d = RMS difference over the window's valid values. It is a
    strictly proper score for a predictive distribution: a collapsed sampler (every sample the mean) and an
    over-dispersed one both score worse than samples as spread as the truth's uncertainty.
    """
    m = mask[None, ..., None].to(samples.dtype)
    n = m.sum(dim=(2, 3)).clamp(min=1) * 1.0                                 # (1, B) valid steps
    width = samples.shape[-1]
    to_truth = (((samples - y[None]) ** 2 * m).sum(dim=(2, 3)) / (n * width)).sqrt()        # (K, B)
    diff = samples[:, None] - samples[None]                                  # (K, K, B, T, D)
    between = ((diff ** 2 * m[None]).sum(dim=(3, 4)) / (n[None] * width)).clamp(min=1e-12).sqrt()
    k = samples.shape[0]
    spread = (between.sum(dim=(0, 1)) - between.diagonal(dim1=0, dim2=1).sum(dim=-1)) / max(k * (k - 1), 1)
    return (to_truth.mean(dim=0) - 0.5 * spread).sum()


def _val_batch(model: nn.Module, objective: Objective, x: torch.Tensor, y: torch.Tensor, m: torch.Tensor,
               cfg: dict[str, Any], b: int) -> tuple[float, float]:
    """(score sum, count) of one validation batch: the training loss, or for the CVAE the energy score of
    `val_samples` prior samples per window (the quantity generation cares about: z ~ N(0, I), not the encoder)."""
    k = int(cfg.get("val_samples") or 0)
    net = getattr(model, "module", model)
    if objective.arch != "cvae" or k < 2:
        s, n = objective(model, x, y, m, None)
        return float(s), float(n)
    g = torch.Generator(device=x.device).manual_seed(int(cfg["seed"]) * 100003 + b)   # same z every epoch
    z = torch.randn(k, x.shape[0], net.latent, generator=g, device=x.device)
    samples = torch.stack([net.decode(x, z[i]) for i in range(k)])
    return float(energy_score_sum(samples, y, m)), float(x.shape[0])


def _evaluate(model: nn.Module, objective: Objective, ws: WindowSet, cfg: dict[str, Any], rank: int, world: int,
              device: torch.device) -> float:
    """Mean validation score over every val_stride-th window (sharded over ranks), on the final objective (full
    KL weight: epochs during a KL warm-up are not favoured by their smaller weight); CVAE: see _val_batch."""
    model.eval()
    idx = np.arange(0, len(ws), max(int(cfg["val_stride"]), 1))[rank::world]
    tot, cnt = 0.0, 0.0
    bs = int(cfg["batch_size"])
    with torch.no_grad():
        for b in range(0, len(idx), bs):
            x, y, m = (t.to(device) for t in ws.batch(idx[b:b + bs]))
            s, n = _val_batch(model, objective, x, y, m, cfg, b * world + rank)
            tot += s
            cnt += n
    tot, cnt = _allreduce([tot, cnt], world, device)
    model.train()
    return tot / max(cnt, 1.0)


@dataclass
class LoopState:
    """Where the loop is and how it has gone (checkpointed as a plain dict; names are the checkpoint's keys)."""

    lr: float
    phase: int = 0
    epoch: int = 0
    batch: int = 0
    best: float = math.inf
    best_epoch: int = -1
    bad: int = 0
    loss_sum: float = 0.0
    loss_cnt: float = 0.0
    history: list[dict[str, Any]] = field(default_factory=list)
    stop: str = ""

    def new_phase(self, lr: float) -> None:
        """Start the next training phase from scratch (fresh lr, no best yet)."""
        self.__dict__.update(LoopState(lr, phase=self.phase + 1).__dict__)


@dataclass
class Data:
    """The windows a run trains and validates on, with the scalers that standardised them."""

    train: WindowSet
    val: WindowSet
    x_scaler: Scaler
    y_scaler: Scaler
    widths: list[int]


@dataclass
class Where:
    """The process: rank, world size, device, run folder."""

    rank: int
    world: int
    device: torch.device
    run_dir: Path


@dataclass
class Session:
    """Everything one run's loop touches: config, data, model (and its DDP wrapper), optimiser, schedule, log."""

    cfg: dict[str, Any]
    where: Where
    data: Data
    model: nn.Module
    net: nn.Module
    opt: torch.optim.Optimizer
    plateau: torch.optim.lr_scheduler.ReduceLROnPlateau
    state: LoopState
    log: _Log
    phases: list[str]

    @property
    def phase(self) -> str:
        """Name of the current phase (main | pca | both)."""
        return self.phases[self.state.phase]

    @property
    def best_name(self) -> str:
        """File of the current phase's best weights."""
        return "pretrain_best.pt" if self.phase == "pca" else "best.pt"

    @property
    def max_epochs(self) -> int:
        """Epoch budget of the current phase."""
        return int(self.cfg["pretrain_epochs"] if self.phase == "pca" else self.cfg["epochs"])


def _make_plateau(cfg: dict[str, Any], opt: torch.optim.Optimizer) -> torch.optim.lr_scheduler.ReduceLROnPlateau:
    """The thesis' schedule as ReduceLROnPlateau (lr / 10 while it stays >= min_lr); early stopping = no cuts.

    Keras counts `patience` bad epochs then acts; torch acts after patience + 1, hence patience - 1. Any
    decrease of the validation loss is an improvement (absolute threshold 1e-12).
    """
    lr = float(opt.param_groups[0]["lr"])
    cuts = math.floor(math.log10(lr / float(cfg["min_lr"])) + 1e-9) if cfg["schedule"] == "thesis" else 0
    return torch.optim.lr_scheduler.ReduceLROnPlateau(
        opt, mode="min", factor=0.1, patience=max(int(cfg["patience"]) - 1, 0), threshold=1e-12,
        threshold_mode="abs", min_lr=lr * 10.0 ** -max(cuts, 0), eps=1e-12)


def _resume_config(cfg: dict[str, Any], run_dir: Path) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(config, last checkpoint or None): a resumed run keeps its saved settings (refusing changed ones)."""
    last = run_dir / "last.pt"
    if not last.exists():
        return cfg, None
    ckpt = load_checkpoint(last)
    saved = json.loads(ckpt["config_json"])
    free = ("epochs", "threads", "device", "target_widths")
    changed = {k for k in saved if k not in free and cfg.get(k) is not None and saved.get(k) != cfg.get(k)}
    if changed:
        raise InputError(f"run folder was started with different settings ({sorted(changed)})",
                         path=run_dir, hint="resume with the same options or use a new --out folder")
    return {**saved, "epochs": cfg["epochs"], "threads": cfg.get("threads"), "device": cfg.get("device")}, ckpt


def _load_data(cfg: dict[str, Any]) -> Data:
    """Standardised train and val windows of the config's utterances (sets cfg["subject"] when defaulted)."""
    with Corpus(cfg["corpus"]) as corpus:
        role, subject = data_filter(cfg, corpus)
        cfg["fps"] = corpus.fps  # the corpus clock (config.json, summary.json): windows are frames at this rate
        inputs, targets = selections(cfg)
        xs, ys = scaler_for(corpus, inputs), scaler_for(corpus, targets)
        n, pad = int(cfg["window"]), bool(cfg["pad"])
        windows = {split: build_windows(corpus, corpus.select(split, role=role, subject=subject), inputs,
                                        targets, xs, ys, n=n, pad=pad) for split in ("train", "val")}
        return Data(windows["train"], windows["val"], xs, ys, target_widths(cfg, corpus))


def _open_session(cfg: dict[str, Any], where: Where, ckpt: dict[str, Any] | None) -> Session:
    """Build the model, optimiser, schedule and log; restore them from `ckpt` when resuming."""
    data = _load_data(cfg)
    cfg["target_widths"] = data.widths
    if where.rank == 0:
        (where.run_dir / "config.json").write_text(json.dumps(cfg, indent=2), encoding="utf-8")
    torch.manual_seed(int(cfg["seed"]))
    model = registry.build(cfg, data.train.x.shape[1], data.widths).to(where.device)
    phases = ["pca", "both"] if registry.kind(cfg["model"]).arch == "joint" else ["main"]
    state = LoopState(lr=float(cfg["lr"]))
    log_path = where.run_dir / "metrics.jsonl"
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        state = LoopState(**ckpt["state"])
        if where.rank == 0:
            _truncate_lines(log_path, int(ckpt["metrics_lines"]))
    elif where.rank == 0 and log_path.exists():
        log_path.unlink()
    opt = _make_optimizer(cfg, model, state.lr)
    plateau = _make_plateau(cfg, opt)
    if ckpt is not None:
        opt.load_state_dict(ckpt["optimizer"])
        _restore_plateau(plateau, ckpt, state)
        torch.set_rng_state(ckpt["rng_torch"])
    log = _Log(log_path, where.rank == 0, int(ckpt["metrics_lines"]) if ckpt is not None else 0)
    return Session(cfg, where, data, model, _wrap_ddp(model, cfg, where), opt, plateau, state, log, phases)


def _restore_plateau(plateau: torch.optim.lr_scheduler.ReduceLROnPlateau, ckpt: dict[str, Any],
                     state: LoopState) -> None:
    """Scheduler state from a checkpoint (older checkpoints without one: rebuilt from best / bad)."""
    if "plateau" in ckpt:
        plateau.load_state_dict(ckpt["plateau"])
    else:
        plateau.best, plateau.num_bad_epochs = state.best, state.bad


def _wrap_ddp(model: nn.Module, cfg: dict[str, Any], where: Where) -> nn.Module:
    """The model itself, or its DistributedDataParallel wrapper when several ranks run."""
    if where.world <= 1:
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    return DDP(model, device_ids=[where.device.index] if where.device.type == "cuda" else None,
               find_unused_parameters=registry.kind(cfg["model"]).arch == "joint")


def _save_last(s: Session, why: str) -> None:
    """Save last.pt (the resume point) on rank 0, then log it (a reader seeing the record can rely on it)."""
    if s.where.rank != 0:
        return
    save_checkpoint(s.where.run_dir / "last.pt", {
        "format": CHECKPOINT_FORMAT, "config_json": json.dumps(s.cfg), "model": s.model.state_dict(),
        "optimizer": s.opt.state_dict(), "plateau": s.plateau.state_dict(), "rng_torch": torch.get_rng_state(),
        "state": asdict(s.state), "metrics_lines": s.log.lines + 1,
        "scalers": _scalers_payload(s.data.x_scaler, s.data.y_scaler)})
    s.log(event="checkpoint", kind=why, phase=s.phase, epoch=s.state.epoch, batch=s.state.batch)


def _save_best(s: Session) -> None:
    """Save the best weights with config and scalers on rank 0."""
    if s.where.rank == 0:
        save_checkpoint(s.where.run_dir / s.best_name, {
            "format": CHECKPOINT_FORMAT, "config_json": json.dumps(s.cfg), "model": s.model.state_dict(),
            "scalers": _scalers_payload(s.data.x_scaler, s.data.y_scaler), "epoch": s.state.best_epoch,
            "val_loss": s.state.best, "phase": s.phase})


def _train_epoch(s: Session, objective: Objective, ctx: Progress) -> float:
    """Run (the rest of) one epoch's batches; returns the epoch's mean training loss."""
    cfg, st, w = s.cfg, s.state, s.where
    bs, seed, epoch = int(cfg["batch_size"]), int(cfg["seed"]), st.epoch
    limit = int(cfg["max_windows"]) if cfg.get("max_windows") else None
    order = s.data.train.order(seed + 7919 * st.phase, epoch, limit)
    n_batches = max(math.ceil(len(order) / bs), 1)
    every = int(cfg["checkpoint_every"])
    while st.batch < n_batches:
        ctx.check()
        b = st.batch
        torch.manual_seed(_batch_seed(seed, st.phase, epoch, b, w.rank))
        x, y, m = (t.to(w.device) for t in s.data.train.batch(order[b * bs:(b + 1) * bs][w.rank::w.world]))
        s.opt.zero_grad(set_to_none=True)
        total, cnt = objective(s.net, x, y, m, epoch)
        (total / cnt).backward()
        s.opt.step()
        tot, c = _allreduce([float(total.detach()), float(cnt)], w.world, w.device)
        st.loss_sum, st.loss_cnt, st.batch = st.loss_sum + tot, st.loss_cnt + c, b + 1
        ctx.report((epoch + (b + 1) / n_batches) / max(s.max_epochs, 1),
                   f"{s.phase} epoch {epoch + 1}/{s.max_epochs} batch {b + 1}/{n_batches} "
                   f"loss {st.loss_sum / max(st.loss_cnt, 1):.4f}")
        if every and (b + 1) % every == 0 and b + 1 < n_batches:
            _save_last(s, "batch")
    return st.loss_sum / max(st.loss_cnt, 1.0)


def _step_schedule(s: Session, val_loss: float) -> dict[str, Any]:
    """Best-checkpoint and plateau bookkeeping after an epoch: save best, or reload it and cut the lr, or stop.

    A CVAE is judged only once its KL warm-up is over (before, it is not yet the model it is trained to be).
    """
    st = s.state
    if st.epoch + 1 < int(s.cfg.get("kl_warmup_epochs") or 0) and registry.kind(s.cfg["model"]).arch == "cvae":
        st.best, st.best_epoch = val_loss, st.epoch + 1   # still annealing the KL: keep the latest, judge nothing
        _save_best(s)
        return {"best": True, "lr_step": False}
    best_before = s.plateau.best
    s.plateau.step(val_loss)
    improved = bool(s.plateau.best < best_before)
    lr_now = float(s.opt.param_groups[0]["lr"])
    out = {"best": improved, "lr_step": lr_now < st.lr}
    if improved:
        st.best, st.best_epoch = val_loss, st.epoch + 1
        _save_best(s)
    elif out["lr_step"]:                                    # the thesis: reload the best weights, lr / 10
        s.model.load_state_dict(_best_weights(s.where.run_dir / s.best_name, s.where.rank, s.where.world))
    elif s.plateau.num_bad_epochs == 0:                     # plateau with no lr left to cut
        st.stop = "patience"
    st.lr, st.bad = lr_now, int(s.plateau.num_bad_epochs)
    return out


def _finish_epoch(s: Session, objective: Objective, train_loss: float, t0: float,
                  on_epoch: Callable[[dict[str, Any]], None] | None) -> None:
    """Validate, step the schedule, log the epoch record and checkpoint."""
    st, w = s.state, s.where
    val_loss = _evaluate(s.net, objective, s.data.val, s.cfg, w.rank, w.world, w.device)
    if not (math.isfinite(val_loss) and math.isfinite(train_loss)):
        raise InputError(f"training diverged: loss is {train_loss} (train) / {val_loss} (validation) "
                         f"at epoch {st.epoch + 1}", path=w.run_dir,
                         hint="check the corpus for missing values, or lower the learning rate")
    record = {"phase": s.phase, "epoch": st.epoch + 1, "train_loss": train_loss, "val_loss": val_loss,
              "lr": st.lr, "epoch_time_s": time.monotonic() - t0}
    flags = _step_schedule(s, val_loss)
    record["lr_step"] = flags["lr_step"]
    if flags["best"]:
        record["best"] = True
    st.history.append({k: record[k] for k in ("epoch", "train_loss", "val_loss", "lr")})
    st.epoch, st.batch, st.loss_sum, st.loss_cnt = st.epoch + 1, 0, 0.0, 0.0
    s.log(event="epoch", **record)
    if on_epoch is not None and w.rank == 0:
        on_epoch(record)
    _save_last(s, "epoch")


def _next_phase(s: Session) -> None:
    """After pre-training: reload its best weights and start the joint phase with a fresh optimiser."""
    st = s.state
    if s.phase != "pca":
        st.phase += 1
        return
    s.model.load_state_dict(_best_weights(s.where.run_dir / s.best_name, s.where.rank, s.where.world))
    st.new_phase(float(s.cfg["lr"]))
    s.opt = _make_optimizer(s.cfg, s.model, st.lr)
    s.plateau = _make_plateau(s.cfg, s.opt)
    _save_last(s, "phase")


OVERFIT_RISE = 0.05   # validation loss this fraction above its best at the end of a rising window: overfitting


def _slope(y: list[float]) -> float:
    """Least-squares slope of y against its index."""
    x = np.arange(len(y), dtype=float)
    return float(np.polyfit(x, np.asarray(y, float), 1)[0]) if len(y) >= 2 else 0.0


def overfit_flag(history: list[dict[str, Any]], best_epoch: int, patience: int) -> dict[str, Any] | None:
    """{reason, ...} when a run stopped learning: its best validation loss is at its first epoch (of several),
    or over the last `patience` epochs its validation loss rises (slope > 0, ending OVERFIT_RISE above the
    best) while its training loss falls; None for a run that learns."""
    if len(history) < 2:
        return None
    val = [float(h["val_loss"]) for h in history]
    if best_epoch == 1:
        return {"reason": f"best validation loss at the first epoch ({val[0]:.3g}); the {len(history) - 1} "
                          f"later epochs never improved on it", "rule": "best_epoch_first",
                "best_epoch": 1, "epochs_run": len(history)}
    k = max(int(patience), 3)
    win = history[-k:]
    if len(win) < 3:
        return None
    wv, wt = [float(h["val_loss"]) for h in win], [float(h["train_loss"]) for h in win]
    best = min(val)
    if _slope(wv) > 0 and _slope(wt) < 0 and wv[-1] > best * (1 + OVERFIT_RISE):
        return {"reason": f"over the last {len(win)} epochs validation loss rose {wv[0]:.3g} -> {wv[-1]:.3g} "
                          f"while training loss fell {wt[0]:.3g} -> {wt[-1]:.3g}", "rule": "val_rises_train_falls",
                "best_epoch": int(best_epoch), "epochs_run": len(history)}
    return None


def _summary(s: Session) -> dict[str, Any]:
    """The run summary (also summary.json and the log's done record on rank 0)."""
    st = s.state
    summary = {"run_dir": str(s.where.run_dir), "model": s.cfg["model"], "subject": s.cfg.get("subject"),
               "fps": s.cfg.get("fps"),
               "best_val_loss": st.best, "best_epoch": st.best_epoch, "epochs_run": len(st.history),
               "stop_reason": st.stop or "epochs", "history": st.history, "world": s.where.world}
    flag = overfit_flag(st.history, st.best_epoch, int(s.cfg["patience"]))
    if flag is not None:
        summary["overfit"] = flag
    if s.where.rank == 0:
        s.log(event="done", best_val_loss=st.best, best_epoch=st.best_epoch, stop_reason=summary["stop_reason"])
        with atomic_output(s.where.run_dir / "summary.json") as tmp:   # a launcher reads it as "run complete"
            tmp.write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return summary


def _start(cfg: dict[str, Any], run_dir: Path) -> Session:
    """Set up this process (rank, threads, device, run folder) and open (or resume) the session."""
    rank, world = _dist()
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    where = Where(rank, world, _device(cfg, rank), run_dir)
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
    cfg, ckpt = _resume_config(cfg, run_dir)
    s = _open_session(cfg, where, ckpt)
    if ckpt is None:
        s.log(event="start", config=s.cfg, train_windows=len(s.data.train), val_windows=len(s.data.val),
              world=world, device=str(where.device))
    else:
        s.log(event="resume", phase=s.phase, epoch=s.state.epoch, batch=s.state.batch)
    return s


def train(cfg: dict[str, Any], run_dir: str | Path, ctx: Progress | None = None,
          on_epoch: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Train (or resume) the run in `run_dir`; returns the summary also written to summary.json."""
    ctx = ctx or _Quiet()
    s = _start(cfg, Path(run_dir))
    s.model.train()
    while s.state.phase < len(s.phases):
        objective = Objective(s.cfg, s.data.widths, s.phase)
        while not s.state.stop and s.state.epoch < s.max_epochs:
            t0 = time.monotonic()
            train_loss = _train_epoch(s, objective, ctx)
            _finish_epoch(s, objective, train_loss, t0, on_epoch)
        _next_phase(s)
    summary = _summary(s)
    ctx.report(1.0, f"best val loss {s.state.best:.4f} at epoch {s.state.best_epoch}")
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
    code = 0
    try:
        train(cfg, a.out, _StderrProgress() if rank == 0 else None)
    except InputError as e:
        print(f"headpose: error: {e}", file=sys.stderr)
        code = 1
    if world > 1:
        _leave_group(code)
    return code


def _leave_group(code: int) -> None:
    """Tear the process group down together, then exit without C++ static destructors.

    A rank that left first, or gloo's threads destroyed during interpreter shutdown, aborted the other rank
    ("terminate called without an active exception", SIGABRT) after a finished run, about 1 launch in 20.
    """
    import torch.distributed as dist

    if code == 0:
        dist.barrier()                 # nobody closes its sockets while a peer is still in a collective
    dist.destroy_process_group()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
