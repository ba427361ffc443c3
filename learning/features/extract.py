"""One entry point for every per-frame speech feature kind, so the CLI, the corpus and prediction agree."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from geometry.errors import InputError
from learning.features import audio as A
from learning.features.f0 import yin_f0

EXTRACTORS: dict[str, Callable[..., np.ndarray]] = {"logfbank": A.logfbank, "mfcc": A.mfcc,
                                                    "energy": A.rms_energy, "f0": yin_f0}


def extract(kind: str, samples: np.ndarray, cfg: A.FeatureConfig, n_frames: int | None = None) -> np.ndarray:
    """Frames × dims float32 features of `kind` (logfbank, mfcc, energy, f0) on cfg's clock."""
    if kind not in EXTRACTORS:
        raise InputError(f"'{kind}' is not a speech feature computed from audio",
                         hint=f"audio gives {', '.join(EXTRACTORS)}")
    return np.asarray(EXTRACTORS[kind](samples, cfg, n_frames), np.float32)
