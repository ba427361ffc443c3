"""The Corpus panel's read model (app/jobs/corpus.py) reads the exported corpus lazily (learning.corpus_reader):
statistics and the plot sample streamed one utterance at a time equal numpy over the concatenated pose, the
sample is the old every-step-th frame, and the phone tier reads only the shown take's speaker utterances."""

from __future__ import annotations

import numpy as np

from app.jobs import corpus as panel  # the Corpus panel's read model
from learning.corpus import PHONE_LABELS, CorpusItem, export
from learning.corpus_reader import Corpus


def _corpus(path, rng: np.random.Generator) -> list[CorpusItem]:
    """Forty utterances of two subjects and roles over two takes, pose with a large offset per column."""
    items = []
    for k in range(40):
        n = int(rng.integers(20, 60))
        subject, role = "AB"[k % 2], ("speaker", "listener")[(k // 2) % 2]
        phones = np.zeros((n, len(PHONE_LABELS)), np.uint8)
        phones[np.arange(n), (np.arange(n) // 7 + k) % len(PHONE_LABELS)] = 1
        pose = rng.normal(0, [3, 5, 1, 2, 2, 2], (n, 6)) + [0, 0, 0, 400, -300, 900]
        items.append(CorpusItem(f"u{k:03d}", f"g{k:03d}", subject, role, "AB"[(k + (role == "listener")) % 2],
                                f"T{k % 2 + 1}", 100 * k, 100 * k + n, "words",
                                {"pose": pose, "phones": phones}, None, "train"))
    export(path, items, seed=0, provenance={})
    return items


def test_corpus_view_streams_statistics_and_the_plot_sample(tmp_path, monkeypatch) -> None:
    items = _corpus(tmp_path / "c.h5", np.random.default_rng(0))
    monkeypatch.setattr(panel, "MAX_SCATTER", 70)  # a corpus much larger than the plot shows
    view = panel.load_corpus_view(tmp_path / "c.h5")
    assert sorted(view["utterances"]) == sorted(it.uid for it in items)
    assert view["labels"] == list(PHONE_LABELS)
    view.update(panel.corpus_distribution(tmp_path / "c.h5", view["utterances"]))
    for key in (("A", "speaker"), ("A", "listener"), ("B", "speaker"), ("B", "listener")):
        pose = np.concatenate([np.float32(it.streams["pose"]) for it in sorted(items, key=lambda i: i.uid)
                               if (it.subject, it.role) == key]).astype(float)
        st = view["pose_stats"][key]
        assert st.frames == len(pose)
        np.testing.assert_allclose(st.mean, pose.mean(0), rtol=1e-12)
        np.testing.assert_allclose(st.std, pose.std(0), rtol=1e-9)
        np.testing.assert_array_equal(st.minimum, pose.min(0))
        np.testing.assert_array_equal(st.maximum, pose.max(0))
        np.testing.assert_array_equal(view["pose"][key], pose[:: max(1, len(pose) // 70)])


def test_phone_tier_reads_only_the_take_and_voice_it_shows(tmp_path, monkeypatch) -> None:
    items = _corpus(tmp_path / "c.h5", np.random.default_rng(1))
    read = []
    original = Corpus.array
    monkeypatch.setattr(Corpus, "array", lambda self, uid, stream: read.append(uid) or original(self, uid, stream))
    runs = panel.corpus_phones(str(tmp_path / "c.h5"), "T1", "A", 60.0)
    mine = sorted(it.uid for it in items if (it.take, it.voice, it.role) == ("T1", "A", "speaker"))
    assert sorted(read) == mine and mine
    want = sorted(iv for it in items if it.uid in mine
                  for iv in panel.onehot_intervals(it.streams["phones"], it.start_frame, list(PHONE_LABELS), 60.0))
    np.testing.assert_allclose([r[:2] for r in runs], [w[:2] for w in want], rtol=1e-12)
    assert [r[2] for r in runs] == [w[2] for w in want]


def test_the_index_lists_what_the_utterance_attributes_say(tmp_path) -> None:
    """/index (one read per column) gives the same metadata as reading every utterance's attributes."""
    import shutil

    import h5py

    _corpus(tmp_path / "c.h5", np.random.default_rng(2))
    shutil.copy(tmp_path / "c.h5", tmp_path / "old.h5")
    with h5py.File(tmp_path / "old.h5", "a") as f:
        del f["index"]  # as a corpus exported before the index was added
    with Corpus(tmp_path / "c.h5") as new, Corpus(tmp_path / "old.h5") as old:
        assert list(new.utterances.items()) == list(old.utterances.items())
        assert {u.start_frame for u in new.utterances.values()} == {100 * k for k in range(40)}
