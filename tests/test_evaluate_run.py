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
    assert isinstance(out["repeats"], list)


def test_report_command_writes_html_and_plots(tiny_run, tmp_path, capsys):
    run_dir, corpus = tiny_run
    out = tmp_path / "rep" / "report.html"
    assert main(["report", str(run_dir), "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["report"] == str(out)
    text = out.read_text(encoding="utf-8")
    assert "margin" in text and "smooth_random" in text and "Ding et al. 2015" in text
    assert "How each number was computed" in text
    pngs = sorted((tmp_path / "rep" / "report_files").glob("*.png"))
    assert pngs and all(p.name in text for p in pngs)
    import cv2

    img = cv2.imread(str(pngs[0]))
    assert img is not None and img.shape[1] == 900 and (img < 128).any()


def test_demo_step_scores_review(tiny_run, tmp_path):
    from types import SimpleNamespace

    from app.demo.scoring.review import demo_step
    from app.jobs.base import JobContext

    run_dir, corpus = tiny_run
    assert demo_step(SimpleNamespace(root=tmp_path), JobContext(), {"size": "tiny"}) is None
    state = {"size": "tiny", "runs": {"blstm": str(run_dir)}, "corpus": str(corpus)}
    scores = demo_step(SimpleNamespace(root=tmp_path), JobContext(), state)
    assert state["report"].endswith("report.html") and (tmp_path / "exports" / "report" / "report.html").exists()
    assert {"blstm_pooled_cca", "blstm_rmse_deg", "cca_pooled_margin", "rmse_deg_margin",
            "smooth_random_cca_per_utterance"} <= set(scores)
    assert scores["cca_pooled_margin"] == pytest.approx(scores["blstm_pooled_cca"] - scores["best_null_pooled_cca"])
