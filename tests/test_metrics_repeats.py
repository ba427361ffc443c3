"""Repeated-transcript comparison (Table 6.5 style)."""

from __future__ import annotations

import numpy as np
import pytest

from learning.repeats import normalise_transcript, repeated_transcripts, resample


def test_resample_keeps_shape_of_motion():
    t = np.linspace(0, 1, 101)
    x = np.stack([np.sin(2 * np.pi * t), t, t ** 2], 1)
    y = resample(x, 51)
    assert y.shape == (51, 3)
    assert np.allclose(y, np.stack([np.sin(2 * np.pi * t[::2]), t[::2], t[::2] ** 2], 1), atol=1e-3)


def test_groups_and_matrices():
    rng = np.random.default_rng(0)
    base = np.cumsum(rng.standard_normal((120, 3)), 0)
    items = [
        {"uid": "a", "subject": "B", "transcript": "But I want to be real!", "pose": base},
        {"uid": "b", "subject": "B", "transcript": "but i want to BE real", "pose": resample(base, 140) + 0.5},
        {"uid": "c", "subject": "B", "transcript": "something else", "pose": base},
        {"uid": "d", "subject": "A", "transcript": "but I want to be real", "pose": base},
    ]
    assert normalise_transcript("But I want, to be real!") == "but i want to be real"
    groups = repeated_transcripts(items)
    assert len(groups) == 1 and groups[0]["uids"] == ["a", "b"]
    g = groups[0]
    assert g["frames"] == 130
    assert g["rmse"][0][0] == 0.0 and g["cca"][0][0] == 1.0
    assert g["rmse"][0][1] == pytest.approx(0.5, abs=0.05)     # same motion, offset 0.5
    assert g["cca"][0][1] > 0.99
