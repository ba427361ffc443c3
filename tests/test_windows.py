"""Stride-1 windows: counts, contents against direct slicing, no copies, standardisation round trip."""

from __future__ import annotations

import numpy as np
import pytest
from test_train_fixture import make_corpus

from geometry.errors import InputError
from learning.corpus_reader import Corpus
from learning.windows import StreamSel, build_windows, read_streams, scaler_for

IN, OUT = [StreamSel("logfbank")], [StreamSel("pose", (0, 1, 2))]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    with Corpus(make_corpus(tmp_path_factory.mktemp("w") / "c.h5")) as c:
        yield c


def _windows(c, n=40, pad=False):
    uids = c.split("train")
    return uids, build_windows(c, uids, IN, OUT, scaler_for(c, IN), scaler_for(c, OUT), n=n, pad=pad)


def test_window_count_is_stride_one_and_skips_short(corpus):
    uids, ws = _windows(corpus, n=129)
    lengths = [corpus.utterances[u].frames for u in uids]
    assert any(L < 129 for L in lengths)
    assert len(ws) == sum(L - 128 for L in lengths if L >= 129)


def test_padding_keeps_short_utterances_with_a_mask(corpus):
    uids, ws = _windows(corpus, n=129, pad=True)
    lengths = [corpus.utterances[u].frames for u in uids]
    assert len(ws) == sum(max(L - 128, 1) for L in lengths)
    k = int(np.argmin(lengths))
    idx = np.array([ws.cum[k]])
    _, _, m = ws.batch(idx)
    assert int(m.sum()) == lengths[k]


def test_batch_matches_direct_slicing_of_the_standardised_utterance(corpus):
    uids, ws = _windows(corpus, n=40)
    xs, ys = scaler_for(corpus, IN), scaler_for(corpus, OUT)
    rng = np.random.default_rng(1)
    idx = rng.integers(0, len(ws), 25)
    x, y, m = ws.batch(idx)
    assert bool(m.all())
    # independent reference: enumerate windows utterance by utterance
    ref = [(u, s) for u in uids for s in range(corpus.utterances[u].frames - 39)]
    for j, i in enumerate(idx):
        uid, s = ref[i]
        np.testing.assert_allclose(x[j].numpy(), xs.apply(read_streams(corpus, uid, IN))[s:s + 40], rtol=1e-6)
        np.testing.assert_allclose(y[j].numpy(), ys.apply(read_streams(corpus, uid, OUT))[s:s + 40], rtol=1e-6)


def test_windows_are_views_not_copies(corpus):
    _, ws40 = _windows(corpus, n=40)
    _, ws29 = _windows(corpus, n=29)
    assert len(ws29) > len(ws40)
    assert ws29.x.nbytes == ws40.x.nbytes == sum(corpus.utterances[u].frames for u in ws40.uids) * 40 * 4
    xu, _ = ws40.utterance(1)
    assert np.shares_memory(xu, ws40.x)


def test_standardisation_round_trip_and_train_statistics(corpus):
    uids, ws = _windows(corpus, n=40)
    ys = scaler_for(corpus, OUT)
    raw = np.concatenate([read_streams(corpus, u, OUT) for u in uids])
    np.testing.assert_allclose(ys.undo(ws.y), raw, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(ws.y.mean(0), 0, atol=1e-4)      # train scalers, train split
    np.testing.assert_allclose(ws.y.std(0), 1, atol=1e-3)


def test_order_is_seeded(corpus):
    _, ws = _windows(corpus, n=40)
    assert np.array_equal(ws.order(3, 0), ws.order(3, 0))
    assert not np.array_equal(ws.order(3, 0), ws.order(3, 1))
    assert sorted(ws.order(3, 2)) == list(range(len(ws)))
    assert len(ws.order(3, 0, limit=10)) == 10


def test_bad_window_length_and_missing_split(corpus, tmp_path):
    with pytest.raises(InputError, match="29, 129"):
        _windows(corpus, n=200)
    with Corpus(make_corpus(tmp_path / "nosplit.h5", splits=("train", "test"))) as c:
        with pytest.raises(InputError, match="no 'val' split"):
            c.split("val")


def test_wrong_feature_width_is_refused(tmp_path):
    with Corpus(make_corpus(tmp_path / "w.h5", logfbank_dim=30)) as c:
        with pytest.raises(InputError, match="30 values per frame, expected 40"):
            c.width("logfbank")
