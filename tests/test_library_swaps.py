"""Hand-written code replaced by one shared helper or a library, each checked against the code it replaced or
an independent computation: the shape PCA's SVD (eigen-decomposition of the covariance), the corpus's gap runs
(the run-length code it had), the one JSON conversion, and the waveforms' peak downsampling."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.jobs.corpus import fill_short_gaps, valid_pieces
from app.jobs.stage import plain, to_json_text
from geometry.shape_pca import principal_axes


def test_principal_axes_equal_the_covariance_eigenvectors():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 6)) @ rng.normal(size=(6, 6))
    x -= x.mean(0)
    axes, var = principal_axes(x)
    w, v = np.linalg.eigh(np.cov(x, rowvar=False))
    order = np.argsort(w)[::-1]
    np.testing.assert_allclose(var, w[order], rtol=1e-9)
    sign = np.sign(np.sum(axes * v[:, order].T, axis=1))
    np.testing.assert_allclose(axes * sign[:, None], v[:, order].T, atol=1e-9)


def _old_pieces(pose, pca, max_gap, min_frames):
    """valid_pieces as it was written before true_runs (the reference)."""
    bad = ~(np.isfinite(pose).all(axis=1) & np.isfinite(pca).all(axis=1))
    if not bad.any():
        return [(0, len(bad))]
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    long_gaps = [(a, b) for a, b in zip(starts, stops) if b - a > max_gap or a == 0 or b == len(bad)]
    pieces, cursor = [], 0
    for a, b in long_gaps + [(len(bad), len(bad))]:
        if a - cursor >= min_frames:
            pieces.append((cursor, a))
        cursor = b
    return pieces


def _old_fill_ok(x, max_gap):
    """fill_short_gaps' verdict as it was decided before true_runs."""
    bad = ~np.isfinite(x).all(axis=1)
    if not bad.any():
        return True
    if bad.all():
        return False
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return not ((stops - starts).max() > max_gap or starts[0] == 0 or stops[-1] == len(x))


@pytest.mark.parametrize("seed", range(12))
def test_gap_runs_equal_the_run_length_code_they_replaced(seed):
    rng = np.random.default_rng(seed)
    n = 300
    pose = rng.normal(size=(n, 6))
    for _ in range(rng.integers(0, 6)):
        a = int(rng.integers(0, n))
        pose[a: a + int(rng.integers(1, 40))] = np.nan
    pca = rng.normal(size=(n, 4))
    assert valid_pieces(pose, pca, 12, 30) == _old_pieces(pose, pca, 12, 30)
    filled, ok = fill_short_gaps(pose, 12)
    assert ok == _old_fill_ok(pose, 12)
    if ok:
        assert np.isfinite(filled).all()


def test_one_json_conversion_for_records_output_and_info():
    obj = {"a": np.float32(1.5), "b": np.arange(3), (1, 2): (np.int64(4), Path("/x/y")), "c": [np.bool_(True)]}
    assert plain(obj) == {"a": 1.5, "b": [0, 1, 2], "(1, 2)": [4, "/x/y"], "c": [True]}
    assert json.loads(to_json_text(obj)) == plain(obj)


def test_waveforms_are_drawn_peak_downsampled_and_clipped_to_the_view(qtbot):
    pytest.importorskip("PySide6")
    from app.gui.widgets.frame_viewer import FrameViewer

    viewer = FrameViewer()
    qtbot.addWidget(viewer)
    opts = viewer.wave_curve.opts
    assert opts["autoDownsample"] and opts["downsampleMethod"] == "peak" and opts["clipToView"]
    t = np.arange(160_000) / 16000.0
    y = np.sin(2 * np.pi * 440 * t).astype(np.float32)
    viewer.wave_curve.setData(t, y)
    viewer.wave.setXRange(0, 10, padding=0)
    viewer.resize(400, 300)
    x_drawn, y_drawn = viewer.wave_curve.getData()
    assert len(x_drawn) < len(t) // 10          # drawn from a few points per pixel, not 160 000 samples
    assert y_drawn.max() == pytest.approx(y.max(), abs=1e-3) and y_drawn.min() == pytest.approx(y.min(), abs=1e-3)
