"""The sequential tracker on a rendered sequence with an occlusion, black frames and the face leaving the frame."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_aam_synth import deformation_modes, render, template68, texture  # noqa: E402

from capture.store import STATUS  # noqa: E402
from geometry.errors import InputError  # noqa: E402
from tracking.aam.build import build  # noqa: E402
from tracking.markup import IBUG68  # noqa: E402
from tracking.tracker import ListFrames, Tracker  # noqa: E402

F = 56
OCCLUDED, BLACK, OUTSIDE = range(16, 21), range(28, 32), range(40, 44)
TRAIN = [0, 10, 24, 36, 48, 54]


@pytest.fixture(scope="module")
def sequence():
    """Frames, ground-truth shapes and a model built from a few of them."""
    tex, base, t, modes = texture(seed=1), template68(200) + 200, template68(90), deformation_modes()
    u = np.arange(F) / F
    shapes = []
    for k in range(F):
        ang = 0.12 * np.sin(2 * np.pi * u[k] * 1.5)
        R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        c = [1.5 * np.sin(2 * np.pi * u[k] * 2), np.cos(2 * np.pi * u[k] * 3)]
        s = (t + np.tensordot(c, modes, 1)) @ R.T * (1 + 0.06 * np.sin(2 * np.pi * u[k]))
        shapes.append(s + [150 + 20 * np.sin(2 * np.pi * u[k]), 125 + 8 * np.cos(2 * np.pi * u[k])])
    shapes = np.array(shapes)
    shapes[list(OUTSIDE)] += [260, 0]
    frames = [render(tex, base, s, (240, 300)) for s in shapes]
    rng = np.random.default_rng(0)
    for k in OCCLUDED:
        frames[k] = frames[k].copy()
        frames[k][100:170, 110:200] = rng.integers(0, 255, (70, 90))
    for k in BLACK:
        frames[k] = np.zeros_like(frames[k])
    model = build([frames[i] for i in TRAIN], shapes[TRAIN], markup=IBUG68)
    return frames, shapes, model


def _existing(shapes: np.ndarray) -> dict:
    """Stored arrays with the training frames as annotated edits."""
    ex = {"landmarks": np.full((F, 68, 2), np.nan, np.float32), "status": np.zeros(F, np.uint8)}
    ex["landmarks"][TRAIN] = shapes[TRAIN]
    ex["status"][TRAIN] = STATUS["annotated"]
    return ex


def test_tracks_flags_every_bad_span_and_resumes(sequence):
    """Sub-pixel on tracked frames; every bad span failed/no_face; tracking resumes right after each."""
    frames, shapes, model = sequence
    res = Tracker(model).track(ListFrames(frames), existing=_existing(shapes), frame_hw=(240, 300))
    tracked = res.status == STATUS["tracked"]
    err = np.linalg.norm(res.landmarks - shapes, axis=2).mean(1)
    assert np.nanmean(err[tracked]) < 0.3
    bad = {STATUS["failed"], STATUS["no_face"], STATUS["uncertain"]}
    for span in (OCCLUDED, BLACK, OUTSIDE):
        assert all(res.status[k] in bad for k in span), res.status[list(span)]
        assert np.isnan(res.landmarks[[k for k in span if res.status[k] != STATUS["uncertain"]]]).all()
        assert res.status[span[-1] + 1] == STATUS["tracked"] or res.status[span[-1] + 2] == STATUS["tracked"]
    assert (res.status[TRAIN] == STATUS["annotated"]).all()  # edits are kept
    np.testing.assert_array_equal(res.landmarks[TRAIN], shapes[TRAIN].astype(np.float32))
    assert tracked.sum() >= F - len(TRAIN) - 15


def test_backward_range_from_an_initial_shape(sequence):
    """A backward run over a clean range from a given start shape tracks every frame."""
    frames, shapes, model = sequence
    res = Tracker(model).track(ListFrames(frames), start=2, stop=14, backward=True, init=shapes[13] + 1.5)
    assert (res.status[2:14] == STATUS["tracked"]).all()
    assert (res.status[14:] == STATUS["none"]).all() and (res.status[:2] == STATUS["none"]).all()
    assert np.linalg.norm(res.landmarks[2:14] - shapes[2:14], axis=2).mean() < 0.3


def test_black_stream_and_wrong_frame_size_are_clear_errors(sequence):
    """An all-black stream and a frame of another size raise InputError."""
    frames, shapes, model = sequence
    black = [np.zeros((240, 300), np.uint8)] * 4
    with pytest.raises(InputError, match="black"):
        Tracker(model).track(ListFrames(black))
    with pytest.raises(InputError, match="px"):
        Tracker(model).track(ListFrames(frames[:3]), init=shapes[0], frame_hw=(720, 1280))


def test_studio_range_luma_tracks_as_full_range_grey(sequence):
    """Frames given as studio-range luma (16-235, as a video decoder stores them) with their levels declared
    track to the same statuses and shapes as the full-range grey frames."""
    frames, shapes, model = sequence

    class Studio(ListFrames):
        grey_levels = (16, 235)

    studio = [np.round(16 + f.astype(float) * 219 / 255).astype(np.uint8) for f in frames]
    full = Tracker(model).track(ListFrames(frames), existing=_existing(shapes))
    res = Tracker(model).track(Studio(studio), existing=_existing(shapes))
    np.testing.assert_array_equal(res.status, full.status)
    ok = np.isfinite(full.landmarks).all(axis=(1, 2))
    assert np.abs(res.landmarks[ok] - full.landmarks[ok]).max() < 0.05
    with pytest.raises(InputError, match="black"):  # studio black is 16: still recognised as black
        Tracker(model).track(Studio([np.full((240, 300), 16, np.uint8)] * 4))
