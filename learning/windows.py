"""Stride-1 training windows over a split's utterances, as index arithmetic over the loaded arrays.

Each split's streams are read once into one concatenated, standardised float32 array per side (inputs,
targets). Window i is found from the cumulative per-utterance window counts (O(utterances) memory), so
the number of windows never costs memory; only the batch being assembled is ever copied.
Utterances shorter than n are skipped (as the thesis did) or, with pad=True, kept as one window whose
tail is masked out of the loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from geometry.errors import InputError
from learning.corpus_reader import Corpus
from learning.streams import StreamSel

MIN_STEPS, MAX_STEPS, DEFAULT_STEPS = 29, 129, 129


@dataclass
class Scaler:
    """Per-column mean/std, applied as (x - mean) / std and undone as x * std + mean."""

    mean: np.ndarray
    std: np.ndarray

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Standardise (in the array's last axis)."""
        return (x - self.mean) / self.std

    def undo(self, z: np.ndarray) -> np.ndarray:
        """De-standardise back to real units (degrees, mm, ...)."""
        return z * self.std + self.mean

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @staticmethod
    def from_dict(d: dict) -> Scaler:
        """Inverse of to_dict."""
        return Scaler(np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32))


def scaler_for(corpus: Corpus, sels: list[StreamSel]) -> Scaler:
    """The train-split scaler of the concatenated selected columns."""
    means, stds = [], []
    for s in sels:
        m, sd = corpus.scaler(s.stream)
        cols = list(s.columns) if s.columns is not None else slice(None)
        means.append(m[cols])
        stds.append(sd[cols])
    return Scaler(np.concatenate(means).astype(np.float32), np.concatenate(stds).astype(np.float32))


def read_streams(corpus: Corpus, uid: str, sels: list[StreamSel]) -> np.ndarray:
    """One utterance's selected columns, concatenated (frames × width)."""
    parts = []
    for s in sels:
        a = corpus.array(uid, s.stream)
        if s.columns is not None:
            if max(s.columns) >= a.shape[1]:
                raise InputError(f"stream '{s.stream}' has {a.shape[1]} columns, the model needs "
                                 f"column {max(s.columns)}", path=corpus.path, hint="check --model/--features")
            a = a[:, list(s.columns)]
        parts.append(a)
    lengths = {len(p) for p in parts}
    if len(lengths) != 1:
        raise InputError(f"utterance {uid}: streams have different lengths {sorted(lengths)}",
                         path=corpus.path, hint="rebuild the corpus; features and pose must align per frame")
    return np.concatenate(parts, axis=1)


@dataclass
class WindowSet:
    """All stride-1 windows of n steps over a list of utterances, plus full-utterance access."""

    x: np.ndarray                 # (total frames × Dx), standardised
    y: np.ndarray                 # (total frames × Dy), standardised
    offsets: np.ndarray           # (U+1,) start of each utterance in x/y
    uids: list[str]
    n: int
    pad: bool = False
    counts: np.ndarray = field(init=False)
    cum: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if not MIN_STEPS <= self.n <= MAX_STEPS:
            raise InputError(f"window length {self.n} is outside [{MIN_STEPS}, {MAX_STEPS}]",
                             hint="pick n between 29 and 129 steps")
        lengths = np.diff(self.offsets)
        full = np.maximum(lengths - self.n + 1, 0)
        self.counts = np.where((lengths > 0) & (lengths < self.n), 1, full) if self.pad else full
        self.cum = np.concatenate([[0], np.cumsum(self.counts)]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.cum[-1])

    @property
    def lengths(self) -> np.ndarray:
        """Frames per utterance."""
        return np.diff(self.offsets)

    def locate(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Window indices -> (utterance index, start frame within the utterance)."""
        idx = np.asarray(idx, dtype=np.int64)
        u = np.searchsorted(self.cum, idx, side="right") - 1
        return u, idx - self.cum[u]

    def batch(self, idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(x, y, mask) tensors of shape (B, n, D) / (B, n) for the given window indices."""
        u, start = self.locate(idx)
        t = start[:, None] + np.arange(self.n)[None, :]
        length = self.lengths[u][:, None]
        mask = t < length
        rows = self.offsets[u][:, None] + np.minimum(t, length - 1)
        return torch.from_numpy(self.x[rows]), torch.from_numpy(self.y[rows]), torch.from_numpy(mask)

    def utterance(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Full utterance k as (x, y) views (standardised)."""
        a, b = self.offsets[k], self.offsets[k + 1]
        return self.x[a:b], self.y[a:b]

    def order(self, seed: int, epoch: int, limit: int | None = None) -> np.ndarray:
        """The epoch's window order: a permutation fixed by (seed, epoch), optionally truncated."""
        perm = np.random.default_rng([seed, epoch]).permutation(len(self))
        return perm[:limit] if limit else perm


def build_windows(corpus: Corpus, uids: list[str], inputs: list[StreamSel], targets: list[StreamSel],
                  x_scaler: Scaler, y_scaler: Scaler, *, n: int = DEFAULT_STEPS, pad: bool = False) -> WindowSet:
    """Read and standardise the utterances once and index their windows."""
    xs, ys = [], []
    for uid in uids:
        x = read_streams(corpus, uid, inputs)
        y = read_streams(corpus, uid, targets)
        if len(x) != len(y):
            raise InputError(f"utterance {uid}: {len(x)} feature frames but {len(y)} target frames",
                             path=corpus.path, hint="rebuild the corpus; one feature frame per video frame")
        xs.append(x)
        ys.append(y)
    offsets = np.concatenate([[0], np.cumsum([len(x) for x in xs])]).astype(np.int64)
    dx = sum(len(s.columns) if s.columns else corpus.width(s.stream) for s in inputs)
    dy = sum(len(s.columns) if s.columns else corpus.width(s.stream) for s in targets)
    x = x_scaler.apply(np.concatenate(xs)) if xs else np.zeros((0, dx), np.float32)
    y = y_scaler.apply(np.concatenate(ys)) if ys else np.zeros((0, dy), np.float32)
    ws = WindowSet(np.ascontiguousarray(x, np.float32), np.ascontiguousarray(y, np.float32), offsets, uids, n, pad)
    if len(ws) == 0:
        raise InputError(f"no utterance of {len(uids)} is at least {n} frames long", path=corpus.path,
                         hint="use a shorter window (--window, 29..129) or pad short utterances (--pad)")
    return ws
