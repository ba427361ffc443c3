"""F0 with voicing at the motion rate: a vectorised YIN estimator (difference function, cumulative-mean
normalisation, absolute threshold, parabolic refinement) on windows centred like the other features."""

from __future__ import annotations

from dataclasses import replace
from fractions import Fraction

import numpy as np

from learning.features.audio import PRESETS, FeatureConfig, frame_signal


def yin_f0(x: np.ndarray, cfg: FeatureConfig = PRESETS["thesis"], n_frames: int | None = None, *,
           fmin_hz: float = 60.0, fmax_hz: float = 500.0, threshold: float = 0.15,
           silence_rms: float = 1e-3) -> np.ndarray:
    """Frames × 2: F0 in Hz (0 where unvoiced) and voicing (1/0), one row per feature frame.

    Each analysis window is two longest periods long (lag range plus integration window) and centred
    where the feature frame is; frames quieter than `silence_rms`
    (signal units, RMS) are unvoiced.
    """
    sr = cfg.sample_rate_hz
    tau_max = int(np.ceil(sr / fmin_hz))
    tau_min = max(2, int(np.floor(sr / fmax_hz)))
    W = tau_max  # integration window
    span = W + tau_max
    # a window of `span` samples centred on each feature frame's centre
    wide = replace(cfg, window_frames=Fraction(span) * cfg.fps / sr, preemph=0.0, peak="none")
    frames = frame_signal(np.asarray(x, np.float64), wide, n_frames)
    frames = frames - frames.mean(axis=1, keepdims=True)
    n = frames.shape[1]
    head = frames[:, :W]
    nfft = 1 << int(np.ceil(np.log2(n + W)))
    cross = np.fft.irfft(np.fft.rfft(frames, nfft) * np.conj(np.fft.rfft(head, nfft)), nfft)[:, :tau_max + 1]
    csum = np.concatenate([np.zeros((len(frames), 1)), np.cumsum(frames ** 2, axis=1)], axis=1)
    taus = np.arange(tau_max + 1)
    energy_tau = csum[:, taus + W] - csum[:, taus]
    d = energy_tau[:, :1] + energy_tau - 2.0 * cross
    d[:, 0] = 0.0
    cum = np.cumsum(d[:, 1:], axis=1) / np.arange(1, tau_max + 1)
    cmnd = np.ones_like(d)
    cmnd[:, 1:] = d[:, 1:] / np.maximum(cum, 1e-12)
    tau, value = _first_dip(cmnd, tau_min, tau_max, threshold)
    rms = np.sqrt(np.mean(head ** 2, axis=1))
    voiced = (value < threshold) & (rms >= silence_rms)
    period = _parabolic(cmnd, tau)
    f0 = np.where(voiced, sr / np.maximum(period, 1e-9), 0.0)
    return np.stack([f0, voiced.astype(np.float64)], axis=1).astype(np.float32)


def _first_dip(cmnd: np.ndarray, tau_min: int, tau_max: int, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: the first local minimum below threshold (else the global minimum) and its value."""
    seg = cmnd[:, tau_min:tau_max]
    below = seg < threshold
    # walk to the bottom of the first dip under the threshold
    nxt = np.concatenate([seg[:, 1:], np.full((len(seg), 1), np.inf)], axis=1)
    local_min = below & (seg <= nxt)
    has = local_min.any(axis=1)
    first = np.argmax(local_min, axis=1)
    glob = np.argmin(seg, axis=1)
    idx = np.where(has, first, glob)
    rows = np.arange(len(seg))
    return idx + tau_min, seg[rows, idx]


def _parabolic(cmnd: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Sub-sample lag of the minimum by a parabola through its neighbours."""
    rows = np.arange(len(cmnd))
    t = np.clip(tau, 1, cmnd.shape[1] - 2)
    a, b, c = cmnd[rows, t - 1], cmnd[rows, t], cmnd[rows, t + 1]
    den = a - 2 * b + c
    shift = np.where(np.abs(den) > 1e-12, 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0)
    return t + np.clip(shift, -1, 1)
