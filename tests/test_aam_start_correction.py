"""The generic landmarks' start correction (tracking.aam.start_correction): learnt offsets are recovered,
bad training starts are ignored, and the correction survives the model file (checked on load)."""

from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_aam_synth import dataset, template68  # noqa: E402

from geometry.errors import InputError  # noqa: E402
from tracking.aam import model_io, start_correction  # noqa: E402
from tracking.aam.build import build  # noqa: E402
from tracking.aam.model import apply_affine, invert_affine, normalising_similarity  # noqa: E402
from tracking.markup import IBUG68  # noqa: E402


def _biased(truth: np.ndarray, mean: np.ndarray, canvas_px: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A start that sits canvas_px off the truth in its own frame (it scales with the face), plus 0.2 px noise."""
    A = normalising_similarity(truth, mean)
    return apply_affine(invert_affine(A), apply_affine(A, truth) - canvas_px) + rng.normal(0, 0.2, truth.shape)


def test_learnt_offset_brings_new_starts_to_their_truths():
    """Starts with a known per-point offset (in the face's frame, 90-160 px faces): learnt from 40 faces
    (3 missed and 2 on the wrong face among them), applied to 20 others, they land within noise of the truth."""
    rng = np.random.default_rng(0)
    mean = template68(70.0)
    canvas_px = rng.normal(0, 0.6, (68, 2)) + [0.4, 0.1]
    truths = np.stack([template68(w) + rng.uniform(50, 150, 2) + rng.normal(0, 1.0, (68, 2))
                       for w in rng.uniform(90, 160, 60)])
    starts = [_biased(t, mean, canvas_px, rng) for t in truths]
    starts[0] = starts[1] = starts[2] = None
    starts[3] = starts[3] + 40.0
    starts[4] = starts[4][::-1]
    io = IBUG68.interocular_px(truths)
    c = start_correction.learn(mean, starts[:40], truths[:40], io[:40])
    assert c is not None and c.faces == 35
    np.testing.assert_allclose(c.canvas_px, canvas_px, atol=0.15)
    before = [start_correction.nme(s, t, d) for s, t, d in zip(starts[40:], truths[40:], io[40:], strict=True)]
    after = [start_correction.nme(start_correction.apply(c, mean, s), t, d)
             for s, t, d in zip(starts[40:], truths[40:], io[40:], strict=True)]
    assert np.mean(after) < 0.5 * np.mean(before) and max(after) < min(before), (np.mean(before), np.mean(after))
    assert start_correction.learn(mean, starts[:8], truths[:8], io[:8]) is None  # only 3 usable faces


def test_start_correction_survives_the_model_file_and_a_damaged_one_is_refused(tmp_path):
    """Saved and reloaded, the correction is the same; one with the wrong point count is refused on load."""
    images, shapes = dataset(6, seed=3)
    model = build(images, shapes, markup=IBUG68, levels=1, cascade_stages=(0,))
    assert model_io.load(model_io.save(model, tmp_path / "plain.h5")).start_correction is None
    rng = np.random.default_rng(1)
    model.start_correction = start_correction.StartCorrection(rng.normal(0, 1, (68, 2)), 12, "generic")
    loaded = model_io.load(model_io.save(model, tmp_path / "m.h5")).start_correction
    np.testing.assert_array_equal(loaded.canvas_px, model.start_correction.canvas_px)
    assert (loaded.faces, loaded.source) == (12, "generic")
    with h5py.File(tmp_path / "m.h5", "r+") as f:
        del f["start_correction/canvas_px"]
        f["start_correction"].create_dataset("canvas_px", data=np.zeros((5, 2)))
    with pytest.raises(InputError, match="inconsistent start correction"):
        model_io.load(tmp_path / "m.h5")
