"""A tiny served study: a few short low-resolution clips rendered by the study builder from synthetic motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.jobs.study import Utterance, write_study

FPS = "25"
RATE_HZ = 16000


def make_study(folder: str | Path, n_utts: int = 2, seconds: float = 0.6, runs: tuple[str, ...] = ("blstm",),
               size: tuple[int, int] = (64, 72), replays: int = 1, seed: int = 0) -> Path:
    """Render `n_utts` utterances (truth + one clip per run) and a practice clip; returns the study folder."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * 25))
    t = np.arange(n) / 25.0

    def motion(k: float) -> np.ndarray:
        m = np.zeros((n, 6))
        m[:, 0] = 8 * np.sin(2 * np.pi * k * t)
        m[:, 1] = 5 * np.cos(2 * np.pi * 0.7 * k * t)
        return m

    utts = []
    for i in range(n_utts):
        audio = 0.2 * np.sin(2 * np.pi * (200 + 40 * i) * np.arange(int(seconds * RATE_HZ)) / RATE_HZ)
        motions = {"real": motion(1.0 + i)}
        for j, r in enumerate(runs):
            motions[r] = motion(0.4 + 0.3 * j + i) + rng.normal(scale=0.5, size=(n, 6))
        utts.append(Utterance(f"T00-u{i:02d}", "A", motions, audio, RATE_HZ))
    practice = Utterance("T09-u99", "A", {"real": motion(0.5)}, np.zeros(int(seconds * RATE_HZ)), RATE_HZ)
    write_study(folder, utts, practice, FPS, seed=seed, replays=replays, size=size)
    return Path(folder)
