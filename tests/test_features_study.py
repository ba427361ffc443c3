"""Features beyond the filter bank: the correlation study against numpy and scikit-learn, its marks on a corpus
too small to mean anything, the trained front ends (one epoch), computed streams in training, text features."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_train_fixture import make_corpus

from app.cli import main as cli

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return make_corpus(tmp_path_factory.mktemp("c") / "corpus.h5", n_utts=12, min_len=150, max_len=260)


def test_library_deltas_and_pre_emphasis_equal_the_hand_written_formulas():
    from learning.features.audio import deltas, pre_emphasis

    x = np.random.default_rng(0).normal(size=(40, 5))
    padded = np.pad(x, ((2, 2), (0, 0)), mode="edge")
    old = (sum(t * (padded[2 + t:2 + t + 40] - padded[2 - t:2 - t + 40]) for t in (1, 2)) / 10).astype(np.float32)
    assert np.max(np.abs(deltas(x) - old)) < 1e-6
    s = np.random.default_rng(1).normal(size=1000).astype(np.float32)
    assert np.array_equal(pre_emphasis(s, 0.97), np.append(s[0], s[1:] - 0.97 * s[:-1]))
    d = np.asarray(s, np.float64)
    assert np.allclose(pre_emphasis(d, 0.97), np.append(d[:1], d[1:] - 0.97 * d[:-1]), atol=1e-12)


def test_correlate_json_matches_numpy_pearson_and_sklearn_cca(corpus, capsys):
    from sklearn.cross_decomposition import CCA

    from learning.corpus_reader import Corpus
    from learning.correlate import busso

    assert cli(["corpus", "correlate", str(corpus), "--features", "energy,busso,logfbank", "--permutations", "10",
                "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    keys = {"feature", "speakers", "axis", "statistic", "per_utterance", "mean", "best", "conc", "p", "chance",
            "meaningful"}
    assert all(keys <= set(r) for r in rows)
    with Corpus(corpus) as c:
        energy = next(r for r in rows if r["feature"] == "energy" and r["speakers"] == "A" and r["axis"] == "yaw")
        for uid, r in energy.items() if False else energy["per_utterance"].items():
            e, rot = c.array(uid, "energy")[:, 0].astype(float), c.array(uid, "pose")[:, 1].astype(float)
            assert abs(r - np.corrcoef(e, rot)[0, 1]) < 1e-6
        cca = next(r for r in rows if r["feature"] == "busso" and r["speakers"] == "B")
        for uid, r in cca["per_utterance"].items():
            x = busso(c.array(uid, "f0"), c.array(uid, "energy"))
            y = c.array(uid, "pose")[:, :3].astype(float)
            u, v = CCA(n_components=1, scale=False, max_iter=5000, tol=1e-12).fit(x, y).transform(x, y)
            assert abs(r - abs(np.corrcoef(u[:, 0], v[:, 0])[0, 1])) < 1e-3
    lf = next(r for r in rows if r["feature"] == "logfbank" and r["speakers"] == "A+B")
    assert lf["meaningful"] is False and lf["meaningful_conc"] is True   # 40 dims on < 430 frames each: marked
    assert 0 < lf["chance"] <= 1 and 0 < lf["p"] <= 1


def test_tiny_corpus_never_prints_a_cca_without_chance_and_mark(tmp_path, capsys):
    tiny = make_corpus(tmp_path / "tiny.h5", n_utts=4, min_len=38, max_len=46)
    assert cli(["corpus", "correlate", str(tiny), "--permutations", "5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    start = next(i for i, s in enumerate(lines) if s.startswith("Tables 4.2"))
    body = [s for s in lines[start + 3:] if s.strip() and not s.startswith("†")]
    assert body and all("†" in s and s.count("+") >= 4 for s in body)     # value, chance, value, chance; marked
    html = tmp_path / "study.html"
    assert cli(["corpus", "correlate", str(tiny), "--permutations", "5", "--json", "--out", str(html)]) == 0
    rows = [r for r in json.loads(capsys.readouterr().out)["rows"] if r["statistic"] == "cca"]
    assert rows and all(r["meaningful"] is False and np.isfinite(r["chance"]) for r in rows)
    page = html.read_text()
    assert page.count("<img") >= 2 and "†" in page


def test_front_ends_learn_extract_and_feed_a_blstm(corpus, tmp_path, capsys):
    from learning.corpus_reader import Corpus
    from learning.features.frontend import build, load, matched_hidden, n_params
    from learning.predict import evaluate, load_run
    from learning.train import load_checkpoint

    for net in ("dft", "wave"):
        out = tmp_path / net
        assert cli(["features", "learn", str(corpus), "--network", net, "--out", str(out), "--epochs", "1",
                    "--hidden", "16,16", "--json"]) == 0
        s = json.loads(capsys.readouterr().out)
        assert s["epochs_run"] == 1 and s["device"] == "cpu" and s["in_dim"] == (268 if net == "dft" else 534)
        assert load_checkpoint(out / "best.pt")["kind"] == "frontend"
    ref = n_params(build("dft", 268, [128, 128, 128], 0.25))          # Network 1 at its default size
    wave = build("wave", 534, matched_hidden("wave", 534, ref, 3, 0.25), 0.25)
    assert abs(n_params(wave) - ref) < 0.02 * ref and n_params(wave.front) > 40 * n_params(build(
        "dft", 268, [8], 0.25).front)                                     # the same size, the weight moved front
    with Corpus(corpus) as c:
        uid = c.split("test")[0]
        feats = c.array(uid, f"learned:{tmp_path / 'wave'}")
        assert feats.shape == (len(c.array(uid, "pose")), 40)
        audio = c.array(uid, "audio")[:, 0]
    assert np.allclose(load(tmp_path / "wave").features(audio, len(feats)), feats)
    import soundfile as sf

    sf.write(tmp_path / "a.wav", audio, 16000, subtype="FLOAT")
    assert cli(["features", str(tmp_path / "a.wav"), "--kind", f"learned:{tmp_path / 'wave'}", "--out",
                str(tmp_path / "f.npy"), "--frames", str(len(feats))]) == 0
    assert np.allclose(np.load(tmp_path / "f.npy"), feats, atol=1e-5)
    capsys.readouterr()
    run = tmp_path / "run"
    assert cli(["train", str(corpus), "--model", "blstm", "--features", f"learned:{tmp_path / 'dft'}", "--out",
                str(run), "--epochs", "1", "--hidden", "8", "--window", "40", "--threads", "1", "--json"]) == 0
    capsys.readouterr()
    score = evaluate(load_run(run), corpus, "test")
    assert np.isfinite(score["rmse_deg"]) and np.isfinite(score["mean_pose_rmse_deg"])


def test_words_align_to_the_phone_runs_and_hold_over_their_frames():
    from learning.features.text import WORD_COLUMNS, align_words, words_stream

    frames = ["sil"] * 3 + ["TH"] * 2 + ["IH1"] * 4 + ["NG"] * 2 + ["K"] * 2 + ["sp"] * 3 + ["SH"] * 3 + \
        ["IY1"] * 5 + ["sil"] * 2
    words = align_words(["think", "she"], frames)
    assert [(w.start, w.end) for w in words] == [(3, 13), (16, 24)]
    x = words_stream(words, frames, len(frames))
    col = {c: i for i, c in enumerate(WORD_COLUMNS)}
    assert x[3:13, col["in_word"]].all() and not x[13:16, col["in_word"]].any()
    assert x[3, col["onset"]] == 1 and x[12, col["offset"]] == 1 and x[16, col["onset"]] == 1
    assert x[5:9, col["stress1"]].all() and x[16, col["position"]] == 1.0 and x[3, col["position"]] == 0.0
    assert 0 < x[3, col["zipf"]] < 1


def test_text_parse_gives_table_4_6(capsys):
    from learning.features.text import parser_note

    if parser_note():
        pytest.skip(parser_note())
    assert cli(["text", "parse", "I am the happiest baker on the planet right now!", "--json"]) == 0
    toks = json.loads(capsys.readouterr().out)["tokens"]
    assert [t["pos_spacy2"] for t in toks] == ["PRON", "VERB", "DET", "ADJ", "NOUN", "ADP", "DET", "NOUN", "ADV",
                                               "ADV", "PUNCT"]
    assert [t["tag"] for t in toks] == ["PRP", "VBP", "DT", "JJS", "NN", "IN", "DT", "NN", "RB", "RB", "."]
