"""The streaming corpus writer: running scalers equal the batch ones, a generator export equals a list export."""

from __future__ import annotations

import h5py
import numpy as np

from learning.corpus import CorpusItem, RunningStats, export, fit_scalers


def _items(rng: np.random.Generator, n: int = 9) -> list[CorpusItem]:
    """Utterances with random streams of random lengths, split over train / val / test."""
    out = []
    for i in range(n):
        frames = int(rng.integers(3, 40))
        streams = {"mfcc": rng.normal(5.0, 3.0, (frames, 13)).astype(np.float32),
                   "pose": rng.normal(0, 10, (frames, 6)).astype(np.float32),
                   "phones": (rng.random((frames, 4)) < 0.3).astype(np.uint8)}
        split = ("train", "train", "val", "test")[i % 4]
        out.append(CorpusItem(f"u{i:02d}-A-speaker", f"u{i:02d}", "A", "speaker", "A", "T01", 10 * i,
                              10 * i + frames, "words", streams, rng.normal(0, 0.1, frames * 267), split))
    return out


def test_running_stats_equal_numpy_over_the_concatenation():
    rng = np.random.default_rng(0)
    blocks = [rng.normal(1e3, 2.0, (int(rng.integers(1, 30)), 5)) for _ in range(40)]
    rs = RunningStats()
    for b in blocks:
        rs.add(b)
    cat = np.concatenate(blocks)
    np.testing.assert_allclose(rs.mean, cat.mean(0), rtol=1e-13)
    np.testing.assert_allclose(np.sqrt(rs.m2 / rs.n), cat.std(0), rtol=1e-10)


def test_streamed_export_equals_the_batch_scalers_and_a_list_export(tmp_path):
    items = _items(np.random.default_rng(1))
    export(tmp_path / "list.h5", items, seed=3, provenance={"stage": "test"})
    export(tmp_path / "gen.h5", (it for it in items), seed=3, provenance={"stage": "test"})
    batch = fit_scalers(items)
    with h5py.File(tmp_path / "list.h5") as a, h5py.File(tmp_path / "gen.h5") as b:
        for name, (m, sd) in batch.items():
            np.testing.assert_allclose(a[f"scalers/{name}/mean"][()], m, rtol=1e-6)
            np.testing.assert_allclose(a[f"scalers/{name}/std"][()], sd, rtol=1e-6)
        names: list[str] = []
        a.visit(names.append)
        for key in names:
            if isinstance(a[key], h5py.Dataset):
                assert np.array_equal(a[key][()], b[key][()]), key
        assert list(a["index/uid"].asstr()[()]) == sorted(it.uid for it in items)
