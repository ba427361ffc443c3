"""Putting every stream of a take on one frame clock: from timecodes, or by audio cross-correlation."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from capture.timecode import to_frames
from geometry.errors import InputError

SILENT_RMS = 1e-4  # below -80 dBFS (after removing the mean) a recording carries nothing to align on


def timecode_offsets(start_timecodes: dict[str, str], rate: Fraction,
                     drop_frame: bool | None = None) -> dict[str, int]:
    """Frames each stream starts after the earliest one (the take's clock origin), from start timecodes."""
    frames = {k: to_frames(tc, rate, drop_frame) for k, tc in start_timecodes.items()}
    origin = min(frames.values())
    return {k: v - origin for k, v in frames.items()}


@dataclass
class AudioOffset:
    """Result of aligning two recordings: `lag_s` > 0 when the signal starts after the reference."""

    lag_s: float
    confidence: float  # normalised correlation at the peak, 0..1
    peak_ratio: float  # peak over the best peak outside +-5 ms: > 2 is unambiguous


def audio_offset(reference: np.ndarray, signal: np.ndarray, rate: int, max_lag_s: float = 10.0) -> AudioOffset:
    """Offset of `signal` relative to `reference` by FFT cross-correlation with sub-sample refinement.

    A sound at time t in the reference appears at time t - lag_s in `signal` (signal started lag_s later).
    """
    ref = _whiten(np.asarray(reference, np.float64))
    sig = _whiten(np.asarray(signal, np.float64))
    from scipy.signal import correlate, correlation_lags  # imported here: scipy.signal takes seconds to import

    corr = correlate(ref, sig, mode="full", method="fft")
    lags = correlation_lags(ref.size, sig.size, mode="full")
    keep = np.abs(lags) <= int(max_lag_s * rate)
    corr, lags = corr[keep], lags[keep]
    k = int(np.argmax(corr))
    peak = corr[k]
    frac = 0.0
    if 0 < k < corr.size - 1:  # parabolic interpolation of the peak
        a, b, c = corr[k - 1], corr[k], corr[k + 1]
        denom = a - 2 * b + c
        frac = 0.5 * (a - c) / denom if denom != 0 else 0.0
    guard = max(1, int(0.005 * rate))
    outside = np.abs(np.arange(corr.size) - k) > guard
    second = corr[outside].max() if outside.any() else 0.0
    overlap = _overlap_energy(ref, sig, int(lags[k]))
    conf = float(np.clip(peak / overlap, 0, 1)) if overlap > 0 else 0.0
    return AudioOffset(lag_s=(lags[k] + frac) / rate, confidence=conf,
                       peak_ratio=float(peak / second) if second > 0 else float("inf"))


def check_audible(samples: np.ndarray, name: str) -> None:
    """Refuse a silent or constant recording for sync (InputError naming it): it has no peak to align on."""
    x = np.asarray(samples, np.float64)
    rms = float(np.sqrt(np.mean((x - x.mean()) ** 2))) if x.size else 0.0
    if not np.isfinite(rms) or rms < SILENT_RMS:
        raise InputError(f"the audio of {name} is silent or constant (RMS {rms:.1e}); it cannot be synchronised",
                         path=name, hint="check the recording (muted, unplugged?), or import without that audio")


def _whiten(x: np.ndarray) -> np.ndarray:
    """Zero-mean, pre-emphasised signal, y[n] = x[n] - 0.97 x[n-1] (sharpens the correlation peak for speech)."""
    from scipy.signal import lfilter

    return lfilter([1.0, -0.97], [1.0], x - x.mean())


def _overlap_energy(ref: np.ndarray, sig: np.ndarray, lag: int) -> float:
    """sqrt(E_ref * E_sig) over the overlapping part at `lag`, for a normalised correlation."""
    if lag >= 0:
        r = ref[lag: lag + sig.size]
        s = sig[: r.size]
    else:
        s = sig[-lag: -lag + ref.size]
        r = ref[: s.size]
    return float(np.sqrt(np.sum(r * r) * np.sum(s * s)))
