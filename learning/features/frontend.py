"""Trained audio front ends (thesis §4.2.3-4.2.5, Figures 4.5-4.6): a small CNN learnt jointly with a deep BLSTM
that regresses nod, yaw and roll, whose 40-dimensional output after the CNN is then used as a feature.

- Network 1 ("dft"): |DFT| of Hamming-windowed frames 2/fps s long with a hop of 1/fps s (the corpus' own
  rate, exact clock: one frame per video frame), window_samples/2 + 1 coefficients (268 at 59.94 fps and
  16 kHz), each standardised over the training split; 40 filters of length 1 (a per-frame linear map) and a
  ReLU; then the BLSTM.
- Network 2 ("wave"): the raw waveform; a first convolution of 268 filters as long as the analysis window
  (⌈2/fps·16000⌉ = 534 samples) with a stride of one video frame (applied per frame on the exact clock, so
  it never drifts against the video, where the thesis' integer stride of 267 samples would), a ReLU, then 40
  filters of length 36 frames over time and a ReLU; the BLSTM's hidden units are reduced so the whole
  network has as many parameters as Network 1.

Training: MSE on standardised rotations, the corpus' train split (≈ 90 %) against its val split (≈ 10 %),
the test split never seen; Adam, early stopping with patience 5, the best epoch kept. The folder holds
best.pt (the safe checkpoint format of learning.train: tensors and plain values, read with
weights_only=True), metrics.jsonl and summary.json (with the device used).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from geometry.errors import InputError

NETWORKS = ("dft", "wave")
N_FILTERS = 40
N_BINS_THESIS = 268
WAVE_KERNEL_FRAMES = 36
DEFAULTS: dict[str, Any] = {"epochs": 20, "patience": 5, "seed": 0, "hidden": [128, 128], "dropout": 0.25,
                            "window": 59, "stride": 20, "batch_size": 32, "lr": 1e-3, "device": "auto",
                            "threads": None, "role": "speaker"}


def feature_config(fps: Fraction):
    """The thesis front end's framing at `fps` (2 frames window, 1 frame hop, exact clock, Hamming)."""
    from learning.features import audio as A

    return A.at_rate(A.PRESETS["thesis"], fps)


def dft_frames(audio: np.ndarray, n_frames: int, fps: Fraction) -> np.ndarray:
    """|DFT| (frames × window/2+1) of Hamming-windowed frames on the exact video clock (float32)."""
    from learning.features import audio as A

    cfg = feature_config(fps)
    frames = A.frame_signal(np.asarray(audio, np.float64), cfg, n_frames) * A.window_function(cfg)
    return np.abs(np.fft.rfft(frames, axis=-1)).astype(np.float32)


def wave_frames(audio: np.ndarray, n_frames: int, fps: Fraction) -> np.ndarray:
    """Raw waveform frames (frames × window samples) on the exact video clock (float32)."""
    from learning.features import audio as A

    return A.frame_signal(np.asarray(audio, np.float64), feature_config(fps), n_frames).astype(np.float32)


def frame_input(network: str, audio: np.ndarray, n_frames: int, fps: Fraction) -> np.ndarray:
    """The network's per-frame input for one utterance."""
    return dft_frames(audio, n_frames, fps) if network == "dft" else wave_frames(audio, n_frames, fps)


def _torch():
    """torch, imported when a front end is built (the CLI starts without it)."""
    import torch

    return torch


def build(network: str, in_dim: int, hidden: list[int], dropout: float, out_dim: int = 3):
    """The front end + BLSTM + linear head as one torch module."""
    torch = _torch()
    from torch import nn

    from learning.models.blstm import BLSTMStack

    class FrontEnd(nn.Module):
        """Per-frame input (B, T, in_dim) -> 40-d learnt features (B, T, 40)."""

        def __init__(self) -> None:
            super().__init__()
            self.network = network
            if network == "dft":
                self.filters = nn.Linear(in_dim, N_FILTERS)          # 40 filters of length 1 over the bins
            else:
                self.filters = nn.Linear(in_dim, N_BINS_THESIS)      # 268 filters of one window, stride 1 frame
                self.temporal = nn.Conv1d(N_BINS_THESIS, N_FILTERS, WAVE_KERNEL_FRAMES)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            h = torch.relu(self.filters(x))
            if self.network == "wave":
                k = WAVE_KERNEL_FRAMES - 1        # 'same' length: 17 frames of zeros before, 18 after
                padded = nn.functional.pad(h.transpose(1, 2), (k // 2, k - k // 2))
                h = torch.relu(self.temporal(padded).transpose(1, 2))
            return h

    class Net(nn.Module):
        """Front end, BLSTM (dropout between layers), head to the three rotations."""

        def __init__(self) -> None:
            super().__init__()
            self.front = FrontEnd()
            self.stack = BLSTMStack(N_FILTERS, hidden, dropout)
            self.head = nn.Linear(self.stack.out_dim, out_dim)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.head(self.stack(self.front(x)))

    return Net()


def n_params(module) -> int:
    """Trainable parameter count."""
    return int(sum(p.numel() for p in module.parameters() if p.requires_grad))


def matched_hidden(network: str, in_dim: int, reference: int, layers: int, dropout: float) -> list[int]:
    """Hidden units per layer (equal) whose network's parameter count is closest to `reference`."""
    best, best_h = None, 8
    for h in range(8, 513, 2):
        n = n_params(build(network, in_dim, [h] * layers, dropout))
        if best is None or abs(n - reference) < best:
            best, best_h = abs(n - reference), h
        if n > reference:
            break
    return [best_h] * layers


# -- data -------------------------------------------------------------------------------------------------

def _utterances(corpus, split: str, role: str) -> list[str]:
    """uids of a split and role that carry audio and pose."""
    return [u for u in corpus.select(split, role=role) if corpus.has(u, "audio") and corpus.has(u, "pose")]


def load_split(corpus, network: str, split: str, role: str, fps: Fraction) -> list[tuple[np.ndarray, np.ndarray]]:
    """(input frames, rotations) per utterance of a split."""
    out = []
    for u in _utterances(corpus, split, role):
        rot = corpus.array(u, "pose")[:, :3]
        x = frame_input(network, corpus.array(u, "audio")[:, 0], len(rot), fps)
        out.append((x, rot))
    return out


def windows(seqs: list[tuple[np.ndarray, np.ndarray]], n: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Windows of n frames every `stride` frames (an utterance shorter than n: one window of its length,
    zero-padded, its padding masked by NaN targets)."""
    xs, ys = [], []
    for x, y in seqs:
        if len(x) < n:
            xp = np.zeros((n, x.shape[1]), np.float32)
            yp = np.full((n, y.shape[1]), np.nan, np.float32)
            xp[:len(x)], yp[:len(y)] = x, y
            xs.append(xp)
            ys.append(yp)
            continue
        for a in range(0, len(x) - n + 1, stride):
            xs.append(x[a:a + n])
            ys.append(y[a:a + n])
    return np.stack(xs).astype(np.float32), np.stack(ys).astype(np.float32)


# -- training ---------------------------------------------------------------------------------------------

def _device(want: str):
    """CUDA when present (unless told cpu), else CPU."""
    torch = _torch()
    if want == "cpu" or (want == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    return torch.device("cuda")


def _masked_mse(pred, y):
    """MSE over the finite targets."""
    m = ~torch_isnan(y)
    return ((pred - y.nan_to_num()) ** 2 * m).sum() / m.sum().clamp(min=1)


def torch_isnan(t):
    """torch.isnan (kept separate so _masked_mse reads plainly)."""
    return _torch().isnan(t)


def learn(corpus_path: str | Path, network: str, out: str | Path, *, progress: Callable[[str], None] | None = None,
          **options: Any) -> dict[str, Any]:
    """Train a front end on a corpus; writes out/best.pt, metrics.jsonl, summary.json; returns the summary."""
    from capture.rates import parse_rate
    from learning.corpus_reader import Corpus
    from learning.train import CHECKPOINT_FORMAT, save_checkpoint

    torch = _torch()
    if network not in NETWORKS:
        raise InputError(f"unknown network '{network}'", hint="use --network dft or --network wave")
    cfg = {**DEFAULTS, **{k: v for k, v in options.items() if v is not None}, "network": network}
    out = Path(out)
    t_start = time.monotonic()
    with Corpus(corpus_path) as c:
        fps = parse_rate(c.fps)
        cfg.update(corpus=str(Path(corpus_path).resolve()), fps=c.fps, audio_rate_hz=c.audio_rate_hz)
        if c.no_pose:
            raise InputError(f"the corpus has no pose ({c.no_pose})", path=c.path,
                             hint="front ends learn from head rotation: export a reconstructed corpus")
        train_seqs = load_split(c, network, "train", cfg["role"], fps)
        val_seqs = load_split(c, network, "val", cfg["role"], fps)
    if not train_seqs or not val_seqs:
        raise InputError("the corpus needs speaker utterances with audio in both train and val", path=corpus_path,
                         hint="export the corpus again (it holds each utterance's audio)")
    out.mkdir(parents=True, exist_ok=True)
    xcat = np.concatenate([x for x, _ in train_seqs]).astype(np.float64)
    ycat = np.concatenate([y for _, y in train_seqs]).astype(np.float64)
    xm, xs = xcat.mean(0), np.where(xcat.std(0) > 1e-8, xcat.std(0), 1.0)
    if network == "wave":          # one scale for the waveform (a filter sees samples, not coefficients)
        xm, xs = np.zeros_like(xm), np.full_like(xs, float(xcat.std()) or 1.0)
    ym, ys = ycat.mean(0), np.where(ycat.std(0) > 1e-8, ycat.std(0), 1.0)

    def norm(seqs):
        return [(((x - xm) / xs).astype(np.float32), ((y - ym) / ys).astype(np.float32)) for x, y in seqs]

    n, stride = int(cfg["window"]), int(cfg["stride"])
    xtr, ytr = windows(norm(train_seqs), n, stride)
    xva, yva = windows(norm(val_seqs), n, stride)
    in_dim = xtr.shape[2]
    layers = len(cfg["hidden"])
    if network == "wave":
        reference = n_params(build("dft", in_dim // 2 + 1, list(cfg["hidden"]), cfg["dropout"]))
        cfg["hidden"] = matched_hidden("wave", in_dim, reference, layers, cfg["dropout"])
        cfg["matched_to_dft_params"] = reference
    if cfg["threads"]:
        torch.set_num_threads(int(cfg["threads"]))
    torch.manual_seed(int(cfg["seed"]))
    dev = _device(cfg["device"])
    net = build(network, in_dim, list(cfg["hidden"]), float(cfg["dropout"])).to(dev)
    cfg.update(in_dim=in_dim, params=n_params(net), front_params=n_params(net.front), device_used=str(dev))
    opt = torch.optim.Adam(net.parameters(), lr=float(cfg["lr"]))
    rng = np.random.default_rng(int(cfg["seed"]))
    xtr_t, ytr_t = torch.from_numpy(xtr), torch.from_numpy(ytr)
    xva_t, yva_t = torch.from_numpy(xva).to(dev), torch.from_numpy(yva).to(dev)
    best, best_epoch, bad, history = math.inf, 0, 0, []
    log = out / "metrics.jsonl"
    log.write_text("", encoding="utf-8")
    bs = int(cfg["batch_size"])
    for epoch in range(int(cfg["epochs"])):
        t0 = time.monotonic()
        net.train()
        order = rng.permutation(len(xtr))
        tot = 0.0
        for b in range(0, len(order), bs):
            idx = torch.from_numpy(order[b:b + bs])
            x, y = xtr_t[idx].to(dev), ytr_t[idx].to(dev)
            opt.zero_grad(set_to_none=True)
            loss = _masked_mse(net(x), y)
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(idx)
        net.eval()
        with torch.no_grad():
            val = float(np.mean([float(_masked_mse(net(xva_t[i:i + bs]), yva_t[i:i + bs]))
                                 for i in range(0, len(xva_t), bs)]))
        rec = {"epoch": epoch + 1, "train_loss": tot / len(order), "val_loss": val,
               "epoch_time_s": time.monotonic() - t0}
        if not math.isfinite(val):
            raise InputError(f"front-end training diverged at epoch {epoch + 1}", path=out,
                             hint="lower --lr or check the corpus audio")
        if val < best:
            best, best_epoch, bad = val, epoch + 1, 0
            rec["best"] = True
            save_checkpoint(out / "best.pt", {
                "format": CHECKPOINT_FORMAT, "kind": "frontend", "config_json": json.dumps(cfg),
                "model": {k: v.detach().cpu() for k, v in net.state_dict().items()},
                "x_mean": torch.from_numpy(xm.astype(np.float32)), "x_std": torch.from_numpy(xs.astype(np.float32)),
                "y_mean": torch.from_numpy(ym.astype(np.float32)), "y_std": torch.from_numpy(ys.astype(np.float32)),
                "epoch": best_epoch, "val_loss": best})
        else:
            bad += 1
        history.append(rec)
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(rec) + "\n")
        if progress:
            progress(f"{network} epoch {epoch + 1}: train {rec['train_loss']:.4f} val {val:.4f}")
        if bad >= int(cfg["patience"]):
            break
    summary = {"out": str(out), "network": network, "best_epoch": best_epoch, "best_val_loss": best,
               "epochs_run": len(history), "stop_reason": "patience" if bad >= int(cfg["patience"]) else "epochs",
               "params": cfg["params"], "front_params": cfg["front_params"], "hidden": cfg["hidden"],
               "in_dim": in_dim, "device": str(dev), "train_windows": len(xtr), "val_windows": len(xva),
               "wall_s": time.monotonic() - t_start, "fps": cfg["fps"], "history": history}
    (out / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return summary


# -- extraction -------------------------------------------------------------------------------------------

class LearnedFrontEnd:
    """A trained front end loaded from its folder; `features(audio, n_frames)` gives frames × 40."""

    def __init__(self, folder: str | Path) -> None:
        from learning.train import load_checkpoint

        self.folder = Path(folder)
        if not (self.folder / "best.pt").is_file():
            raise InputError("no trained front end here (best.pt missing)", path=self.folder,
                             hint="train one: headpose features learn CORPUS.h5 --network dft --out DIR")
        ck = load_checkpoint(self.folder / "best.pt")
        if ck.get("kind") != "frontend":
            raise InputError("this checkpoint is not a front end", path=self.folder,
                             hint="pass a folder written by `headpose features learn`")
        from capture.rates import parse_rate

        self.cfg = json.loads(ck["config_json"])
        self.network = self.cfg["network"]
        self.fps = parse_rate(self.cfg["fps"])
        self.net = build(self.network, int(self.cfg["in_dim"]), list(self.cfg["hidden"]), float(self.cfg["dropout"]))
        self.net.load_state_dict(ck["model"])
        self.net.eval()
        self.x_mean, self.x_std = ck["x_mean"].numpy(), ck["x_std"].numpy()

    def features(self, audio: np.ndarray, n_frames: int) -> np.ndarray:
        """The 40-d output of the front end (frames × 40, float32), one frame per video frame."""
        torch = _torch()
        x = (frame_input(self.network, audio, n_frames, self.fps) - self.x_mean) / self.x_std
        with torch.no_grad():
            return self.net.front(torch.from_numpy(x.astype(np.float32))[None])[0].numpy().astype(np.float32)


_LOADED: dict[str, LearnedFrontEnd] = {}


def load(folder: str | Path) -> LearnedFrontEnd:
    """A front end, loaded once per process and folder."""
    key = str(Path(folder).resolve())
    if key not in _LOADED:
        _LOADED[key] = LearnedFrontEnd(folder)
    return _LOADED[key]
