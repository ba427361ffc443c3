"""`headpose evaluate RUN_DIR --corpus` on a tiny trained run over a synthetic corpus."""

from __future__ import annotations

import json

import pytest

torch = pytest.importorskip("torch")
from test_train_fixture import make_corpus  # noqa: E402  (the training helper's corpus fixture)

from app.cli import main  # noqa: E402
from learning.nulls import NULL_NAMES  # noqa: E402


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from learning.train import make_config, train

    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("run")
    corpus = make_corpus(d / "corpus.h5", n_utts=18, seed=1)
    cfg = make_config(corpus, "blstm", epochs=3, hidden=[16, 16], window=29, max_windows=400, threads=1,
                      batch_size=32)
    train(cfg, d / "blstm")
    return d / "blstm", corpus


def test_evaluate_run_json(tiny_run, capsys):
    run_dir, corpus = tiny_run
    assert main(["evaluate", str(run_dir), "--corpus", str(corpus), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["utterances"], "the test split is scored"
    u = out["utterances"][0]
    assert {"rmse_deg", "rmse_deg_centred", "pearson_r", "cca_per_utterance"} <= set(u["metrics"])
    assert set(u["nulls"]) == set(NULL_NAMES)
    s = out["summary"]
    assert "cca_pooled" in s and "cca_train_projection" in s
    assert s["nulls"]["mean_pose"]["cca_pooled"] == 0.0   # one training mean for the whole set: constant
    assert "margin" in s["margins"]["cca_pooled"]
