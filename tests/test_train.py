"""Training loop: learns (beats the mean pose on held-out data), reproducible, thesis schedule, safe loading,
clear errors, CVAE samples, CLI train/predict."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from test_train_fixture import make_corpus

from app.cli import main as cli
from geometry.errors import InputError
from learning.predict import evaluate, load_run, predict_corpus
from learning.train import CHECKPOINT_FORMAT, load_checkpoint, make_config, train

torch.set_num_threads(1)
FAST = dict(window=40, hidden=[16, 16], max_windows=512, val_stride=4, threads=1, batch_size=64)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return make_corpus(tmp_path_factory.mktemp("c") / "corpus.h5")


@pytest.fixture(scope="module")
def blstm_run(corpus, tmp_path_factory):
    out = tmp_path_factory.mktemp("r") / "blstm"
    summary = train(make_config(corpus, "blstm", epochs=8, schedule="early", **FAST), out)
    return out, summary


def test_blstm_beats_mean_pose_on_held_out(corpus, blstm_run):
    out, summary = blstm_run
    s = evaluate(load_run(out), corpus, "test")
    print("fixture BLSTM", s)
    assert s["rmse_deg"] < 0.8 * s["mean_pose_rmse_deg"]
    assert s["pooled_cca"] > 0.6 > s["mean_pose_pooled_cca"]
    assert summary["best_val_loss"] < summary["history"][0]["val_loss"]


def test_run_folder_contents(blstm_run):
    out, summary = blstm_run
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["model"] == "blstm" and cfg["subject"] == "A" and cfg["lr"] == 1e-3 and cfg["patience"] == 10
    events = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    epochs = [e for e in events if e["event"] == "epoch"]
    assert len(epochs) == summary["epochs_run"] == 8 and events[-1]["event"] == "done"
    best = load_checkpoint(out / "best.pt")
    assert best["epoch"] == summary["best_epoch"]
    assert abs(best["val_loss"] - min(e["val_loss"] for e in epochs)) < 1e-12


def test_subject_all_pools_every_subject(corpus, tmp_path):
    """subject "all": one model over both subjects' speaker utterances, predicting both subjects' test."""
    from learning.corpus_reader import Corpus

    out = tmp_path / "all"
    train(make_config(corpus, "blstm", epochs=1, subject="all", schedule="early", **FAST), out)
    run = load_run(out)
    assert run.config["subject"] == "all"
    got = predict_corpus(run, corpus, "test")
    with Corpus(corpus) as c:
        want = c.select("test", role="speaker")
    assert sorted(got) == sorted(want) and {r["subject"] for r in got.values()} == {"A", "B"}
    events = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    with Corpus(corpus) as c:
        frames = sum(c.utterances[u].frames - FAST["window"] + 1 for u in c.select("train", role="speaker"))
    assert events[0]["train_windows"] == frames


def test_same_seed_same_curve_other_seed_differs(corpus, tmp_path, blstm_run):
    cfg = make_config(corpus, "blstm", epochs=3, schedule="early", **FAST)
    a = train(cfg, tmp_path / "a")["history"]
    b = train(dict(cfg), tmp_path / "b")["history"]
    c = train(make_config(corpus, "blstm", epochs=3, seed=5, schedule="early", **FAST), tmp_path / "c")["history"]
    assert [h["val_loss"] for h in a] == [h["val_loss"] for h in b]
    assert [h["val_loss"] for h in a] != [h["val_loss"] for h in c]
    assert [h["val_loss"] for h in a] == [h["val_loss"] for h in blstm_run[1]["history"][:3]]


def test_thesis_schedule_reloads_best_and_divides_lr(corpus, tmp_path):
    cfg = make_config(corpus, "blstm", epochs=40, patience=1, lr=3e-2, schedule="thesis", **FAST)
    s = train(cfg, tmp_path / "t")
    lrs = [h["lr"] for h in s["history"]]
    events = [json.loads(line) for line in (tmp_path / "t" / "metrics.jsonl").read_text().splitlines()]
    steps = [e for e in events if e.get("event") == "epoch" and e["lr_step"]]
    assert steps and lrs == sorted(lrs, reverse=True)
    assert set(np.round(np.log10(lrs), 6)) <= set(np.round(np.log10([3e-2, 3e-3, 3e-4, 3e-5]), 6))
    assert min(lrs) >= 1e-5 and len(steps) <= 3
    if s["stop_reason"] == "patience":                  # stopped only once lr / 10 would fall below 1e-5
        assert len(steps) == 3


class _Evil:
    """Pickles to a call of os.mkdir: what a tampered checkpoint would smuggle in."""

    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (os.mkdir, (self.target,))


def test_tampered_checkpoint_is_refused_without_running_code(tmp_path, blstm_run):
    out, _ = blstm_run
    bad = tmp_path / "bad"
    bad.mkdir()
    good = load_checkpoint(out / "best.pt")
    marker = tmp_path / "pwned"
    torch.save({**good, "format": CHECKPOINT_FORMAT, "extra": _Evil(str(marker))}, bad / "best.pt")
    with pytest.raises(InputError, match="refused"):
        load_run(bad)
    assert not marker.exists()
    (bad / "best.pt").write_bytes(b"garbage")
    with pytest.raises(InputError):
        load_run(bad)


def test_clear_errors_for_bad_corpora(tmp_path, blstm_run, corpus):
    with pytest.raises(InputError, match="no 'val' split"):
        train(make_config(make_corpus(tmp_path / "s.h5", splits=("train", "test")), "blstm", **FAST),
              tmp_path / "r1")
    narrow = make_corpus(tmp_path / "n.h5", logfbank_dim=30)
    with pytest.raises(InputError, match="expected 40"):
        train(make_config(narrow, "blstm", **FAST), tmp_path / "r2")
    with pytest.raises(InputError, match="expected 40"):          # model/corpus mismatch at prediction
        predict_corpus(load_run(blstm_run[0]), narrow)
    with pytest.raises(InputError, match="subject 'Z'"):
        train(make_config(corpus, "blstm", subject="Z", **FAST), tmp_path / "r3")
    with pytest.raises(InputError, match="reads logfbank"):
        make_config(corpus, "listener-blstm", features="phones")


def test_cvae_samples_differ_and_stay_in_subject_range(corpus, tmp_path):
    out = tmp_path / "cvae"
    train(make_config(corpus, "cvae", epochs=4, kl_warmup_epochs=2, **FAST), out)
    run = load_run(out)
    res = predict_corpus(run, corpus, "test", samples=100)
    uid, r = next(iter(res.items()))
    pred = r["pred"]
    assert pred.shape == (100, len(r["truth"]), 6)
    assert float(pred.std(axis=0).mean()) > 0.01
    from learning.corpus_reader import Corpus

    with Corpus(corpus) as c:
        allpose = np.concatenate([c.array(u, "pose") for u in c.utterances if c.utterances[u].subject == r["subject"]])
    lo, hi = allpose.min(0), allpose.max(0)
    margin = 0.25 * (hi - lo)
    assert np.all(pred >= lo - margin) and np.all(pred <= hi + margin)


def test_cli_train_and_predict(corpus, tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli(["train", str(corpus), "--model", "pca-pose", "--out", str(out), "--epochs", "2", "--window", "40",
              "--hidden", "8,8", "--max-windows", "256", "--threads", "1", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["epochs_run"] == 2 and summary["model"] == "pca-pose"
    rc = cli(["predict", str(out), str(corpus), "--out", str(tmp_path / "p.npz")])
    assert rc == 0
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        uids = list(z["uids"])
        assert uids and z[f"pred:{uids[0]}"].shape == z[f"truth:{uids[0]}"].shape
    assert cli(["train", str(tmp_path / "missing.h5"), "--model", "blstm", "--out", str(out)]) == 1
