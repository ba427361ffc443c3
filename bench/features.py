"""Seconds of audio processed per second for LogfBank: ours (both presets) beside python_speech_features
and librosa (when installed) on the same audio, in the same run, one thread.

    OMP_NUM_THREADS=1 .venv/bin/python bench/features.py [AUDIO.wav]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np


def _audio() -> np.ndarray:
    """The given file, else the MFA test recording, else 60 s of a synthetic harmonic signal."""
    from learning.features.io import load_audio

    if len(sys.argv) > 1:
        return load_audio(sys.argv[1]).samples
    real = Path(__file__).resolve().parents[1].parent / "shared/data/speech/mfa-test-corpus/acoustic_corpus.wav"
    if real.exists():
        return load_audio(real).samples
    t = np.arange(60 * 16000) / 16000
    return (0.2 * np.sin(2 * np.pi * 130 * t) * (1 + np.sin(2 * np.pi * 3 * t))).astype(np.float32)


def _rate(fn, seconds: float, repeats: int = 5) -> float:
    """Best-of-N audio seconds per wall second."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return seconds / best


def main() -> None:
    from python_speech_features import logfbank as psf_logfbank

    from capture.rates import THESIS_RATE
    from learning.features import audio as A

    x32 = _audio().astype(np.float32)
    x = x32.astype(np.float64)
    dur = len(x) / 16000
    rows = {
        "ours thesis": lambda: A.logfbank(x, A.PRESETS["thesis"]),
        "ours greenwood2018": lambda: A.logfbank(x32, A.PRESETS["greenwood2018"]),
        # the thesis author's published front end, verbatim (signed maximum, float32)
        "python_speech_features": lambda: psf_logfbank(x32 / x32.max(), 16000, 2 / float(THESIS_RATE),
                                                       1 / float(THESIS_RATE), 40, 1024, preemph=0.97),
    }
    try:
        import librosa

        rows["librosa"] = lambda: np.log(librosa.feature.melspectrogram(
            y=x, sr=16000, n_fft=1024, win_length=534, hop_length=267, n_mels=40, htk=True, norm=None,
            power=2.0, center=True) + 1e-10)
    except ImportError:
        print("librosa not installed: skipped (pip install librosa into .venv to compare)")
    rates = {k: _rate(f, dur) for k, f in rows.items()}
    ref = rates["python_speech_features"]
    for k, r in rates.items():
        print(f"{k:<24} {r:9.0f} s audio / s   ratio vs python_speech_features {r / ref:5.2f}")


if __name__ == "__main__":
    main()
