"""Null baselines: predictions that know nothing about the speech, scored with the same metrics.

A model's score means something only beside what chance achieves on the same utterances. Each null maps
(truth of this utterance, reference motion of the subject, rng) to a "prediction" of the same length:

- mean_pose: the reference's mean pose, held constant;
- smooth_random: Gaussian motion with the reference's per-axis power spectrum, mean and variance;
- other_utterance: the ground truth of a different utterance (the audio shuffled);
- circular_shift: with a single utterance and no reference (nothing else to borrow), other_utterance is
  replaced by this utterance's truth circularly shifted by 25-75 % of its length;
- time_reversed: this utterance's ground truth played backwards;
- sinusoid_1hz, linear_ramp: the thesis' sanity signals, scaled to the reference's per-axis mean ± std.

The reference should be training-split motion of the same subject; without one (sequence files only),
the other utterances given are used, never the utterance being scored. No null may equal the truth:
evaluation leaves out any null that does (e.g. every null of a motionless utterance).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
from scipy import signal

NULL_NAMES = ("mean_pose", "smooth_random", "other_utterance", "time_reversed", "sinusoid_1hz", "linear_ramp")
# one utterance and no reference: there is no other utterance, so its own truth is shifted instead
SINGLE_NULL_NAMES = tuple("circular_shift" if n == "other_utterance" else n for n in NULL_NAMES)
MIN_SHIFT_FRACTION = 0.25

NULL_HOW = {
    "mean_pose": "the reference (training) mean pose repeated for every frame",
    "smooth_random": "Gaussian noise shaped to the reference's per-axis Welch power spectrum, scaled to its "
                     "per-axis mean and std (new draw per utterance)",
    "other_utterance": "ground truth of a different test utterance, cut or mirror-extended to this length",
    "circular_shift": "this utterance's own ground truth circularly shifted by 25-75 % of its length (used "
                      "instead of other_utterance when a single utterance is evaluated without a reference)",
    "time_reversed": "this utterance's own ground truth played backwards",
    "sinusoid_1hz": "sin(2π·1 Hz·t) on every axis, scaled to the reference mean ± √2·std",
    "linear_ramp": "a ramp from −1 to 1 on every axis, scaled to the reference mean ± √2·std",
}


def _fit_length(x: np.ndarray, n: int) -> np.ndarray:
    """Cut x to n frames, or extend it by mirroring (no jumps) until it is long enough."""
    x = np.asarray(x, float)
    while len(x) < n:
        x = np.concatenate([x, x[::-1]])
    return x[:n]


def circular_shift(x: np.ndarray, rng: np.random.Generator, min_fraction: float = MIN_SHIFT_FRACTION
                   ) -> np.ndarray:
    """x rolled along frames by a random shift between min_fraction and 1 - min_fraction of its length."""
    n = len(x)
    lo, hi = int(np.ceil(min_fraction * n)), int(np.floor((1 - min_fraction) * n))
    shift = int(rng.integers(max(lo, 1), max(hi, lo, 1) + 1)) if n > 1 else 0
    return np.roll(np.asarray(x, float), shift, axis=0)


def equals_truth(null: np.ndarray, truth: np.ndarray, atol: float = 1e-9) -> bool:
    """True when a null reproduces the truth (then it is no baseline at all)."""
    null, truth = np.asarray(null, float), np.asarray(truth, float)
    return null.shape == truth.shape and bool(np.allclose(null, truth, rtol=0.0, atol=atol))


def reference_stats(reference: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Per-axis mean and std of the pooled reference frames."""
    allf = np.concatenate([np.asarray(r, float) for r in reference])
    return {"mean": allf.mean(axis=0), "std": allf.std(axis=0)}


def reference_psd(reference: list[np.ndarray], nperseg: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis Welch power spectrum averaged over reference sequences (weights = frames): (freqs, psd).

    The segment is as long as the shortest sequence allows (head motion is mostly below 1 Hz), and the
    zero-frequency bin, emptied by detrending, takes its neighbour's value.
    """
    nps = min(nperseg, min(len(r) for r in reference))
    nps = max(nps, 8)
    acc, wsum = None, 0
    for r in reference:
        r = np.asarray(r, float)
        if len(r) < nps:
            continue
        f, p = signal.welch(r, nperseg=nps, axis=0, detrend="constant")
        acc = p * len(r) if acc is None else acc + p * len(r)
        wsum += len(r)
    if acc is None:
        raise ValueError("reference sequences are too short for a spectrum")
    psd = acc / wsum
    psd[0] = psd[1]
    return f, psd


def smooth_random(n: int, freqs: np.ndarray, psd: np.ndarray, mean: np.ndarray, std: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """n frames of Gaussian motion with the given per-axis spectrum (freqs in cycles/frame), mean and std."""
    d = psd.shape[1]
    fr = np.fft.rfftfreq(n)
    amp = np.sqrt(np.stack([np.interp(fr, freqs, psd[:, k]) for k in range(d)], axis=1))
    amp[0] = 0.0
    spec = amp * (rng.standard_normal((len(fr), d)) + 1j * rng.standard_normal((len(fr), d)))
    x = np.fft.irfft(spec, n=n, axis=0)
    s = x.std(axis=0)
    x = x / np.where(s > 0, s, 1.0)
    return mean + x * std


def scaled_signal(u: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """A unit-amplitude 1-D signal (frames,) put on every axis as mean + √2·std·u."""
    return mean[None, :] + np.sqrt(2.0) * std[None, :] * u[:, None]


class NullFactory:
    """Builds every null for one utterance from the subject's reference motion (seeded)."""

    def __init__(self, reference: list[np.ndarray], fps: float, seed: int = 0) -> None:
        self.reference = [np.asarray(r, float) for r in reference]
        self.fps = float(fps)
        self.stats = reference_stats(self.reference)
        self.freqs, self.psd = reference_psd(self.reference)
        self.rng = np.random.default_rng(seed)

    def make(self, name: str, truth: np.ndarray, others: list[np.ndarray]) -> np.ndarray:
        """The null `name` for an utterance with ground truth `truth`; `others` = other utterances' truths."""
        n, d = np.asarray(truth).shape
        m, s = self.stats["mean"][:d], self.stats["std"][:d]
        t_s = np.arange(n) / self.fps
        if name == "mean_pose":
            return np.repeat(m[None, :], n, axis=0)
        if name == "smooth_random":
            return smooth_random(n, self.freqs, self.psd[:, :d], m, s, self.rng)
        if name == "other_utterance":
            pool = others if others else self.reference
            pick = int(self.rng.integers(len(pool)))
            return _fit_length(pool[pick], n)
        if name == "circular_shift":
            return circular_shift(truth, self.rng)
        if name == "time_reversed":
            return np.asarray(truth, float)[::-1].copy()
        if name == "sinusoid_1hz":
            return scaled_signal(np.sin(2 * np.pi * 1.0 * t_s), m, s)
        if name == "linear_ramp":
            return scaled_signal(np.linspace(-1.0, 1.0, n), m, s)
        raise KeyError(f"unknown null {name!r}; known: {', '.join(NULL_NAMES)}")


def margin(model: float, nulls: dict[str, float], higher_is_better: bool) -> dict[str, float | str]:
    """How far the model is ahead of the best null (positive = better than every null)."""
    vals = {k: v for k, v in nulls.items() if v is not None and np.isfinite(v)}
    if not vals:
        return {"best_null": "", "best_null_value": float("nan"), "margin": float("nan")}
    best = max(vals, key=vals.get) if higher_is_better else min(vals, key=vals.get)
    m = model - vals[best] if higher_is_better else vals[best] - model
    return {"best_null": best, "best_null_value": float(vals[best]), "margin": float(m)}


def pairing_permutation_p(truths: list[np.ndarray], preds: list[np.ndarray],
                          score: Callable[[list[np.ndarray], list[np.ndarray]], float],
                          higher_is_better: bool, n_perm: int = 200, seed: int = 0) -> dict[str, float]:
    """Permutation p-value of a set-level score: predictions re-paired with other utterances' truths.

    Every permutation that moves at least one prediction is used when there are few (exact test),
    otherwise n_perm random ones. p = (1 + #{permuted score at least as good}) / (1 + #permutations).
    """
    k = len(truths)
    observed = score(truths, preds)
    if k < 2:
        return {"observed": observed, "p": float("nan"), "permutations": 0}
    if k <= 5:
        perms = [p for p in itertools.permutations(range(k)) if p != tuple(range(k))]
    else:
        rng = np.random.default_rng(seed)
        perms = [tuple(rng.permutation(k)) for _ in range(n_perm)]
    vals = np.array([score(truths, [preds[j] for j in p]) for p in perms])
    better = vals >= observed if higher_is_better else vals <= observed
    return {"observed": float(observed), "p": float((1 + better.sum()) / (1 + len(vals))),
            "permutations": len(vals)}


def circular_shift_p(truth: np.ndarray, pred: np.ndarray, score: Callable[[np.ndarray, np.ndarray], float],
                     fps: float, n_shift: int = 99, min_shift_s: float = 0.5, seed: int = 0) -> float:
    """Per-utterance permutation p-value: the prediction circularly shifted ≥ min_shift_s against the truth."""
    n = min(len(truth), len(pred))
    lo = int(min_shift_s * fps)
    if n - 2 * lo < 2:
        return float("nan")
    rng = np.random.default_rng(seed)
    shifts = rng.integers(lo, n - lo, size=n_shift)
    t, p = np.asarray(truth)[:n], np.asarray(pred)[:n]
    observed = score(t, p)
    vals = np.array([score(t, np.roll(p, s, axis=0)) for s in shifts])
    return float((1 + (vals >= observed).sum()) / (1 + n_shift))
