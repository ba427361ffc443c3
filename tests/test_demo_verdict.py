"""`headpose demo` ends with a verdict table: one row per stage with metric, unit, target and pass; each score
key once, booleans as yes/no (the demo's steps stubbed: the table, not the pipeline, is under test here)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from app.cli import main
from app.demo import pipeline
from app.demo.verdict import TARGETS, dedupe, verdict

FAKE = {
    "ingest": {"takes": 2, "video_offset_err_frames_max": 0},
    "corpus": {"utterances": 36.0, "feature_frames_match": True},
    "learning": {"blstm_rmse_deg": 4.0, "blstm_learns": False, "cvae_first_utterance_sample_std_deg": 1.1},
    "review": {"blstm_rmse_deg": 3.9, "cca_pooled_margin": -0.02},
}


@pytest.fixture
def fake_demo(monkeypatch, tmp_path):
    steps = [(f"m.{k}", k, lambda project, ctx, state, k=k: dict(FAKE[k])) for k in FAKE]
    monkeypatch.setattr(pipeline, "available_steps", lambda: steps)
    import capture.synthetic

    monkeypatch.setattr(capture.synthetic, "generate", lambda out, **kw: SimpleNamespace(root=tmp_path / "demo"))
    return tmp_path


def test_demo_json_has_a_verdict_row_per_stage(fake_demo, capsys):
    assert main(["demo", "--out", str(fake_demo / "demo"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["stage"]: r for r in out["verdict"]}
    assert set(rows) == {"ingest", "corpus", "learning", "review"}
    for r in rows.values():
        assert {"metric", "unit", "target", "pass", "value"} <= set(r)
    assert rows["ingest"]["pass"] is True and rows["corpus"]["pass"] is True
    assert rows["learning"]["pass"] is False and rows["review"]["pass"] is False   # -0.02 below 0
    assert rows["review"]["target"] == ">= 0 CCA"
    # each key once: the review's RMSE (scored beside the nulls) replaces the learning step's
    assert "blstm_rmse_deg" not in out["scores"]["learning"] and out["scores"]["review"]["blstm_rmse_deg"] == 3.9
    assert "utterance:" in out["utterances"]
    assert set(out["seconds"]) == {"generate", *FAKE} and all(v >= 0 for v in out["seconds"].values())


def test_demo_text_prints_yes_no_and_the_table(fake_demo, capsys):
    assert main(["demo", "--out", str(fake_demo / "demo")]) == 0
    text = capsys.readouterr().out
    assert "feature_frames_match               yes" in text and "blstm_learns                       no" in text
    assert "video_offset_err_frames_max" in text and "FAIL" in text and "pass" in text
    assert text.count("blstm_rmse_deg") == 1


def test_targets_are_documented():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "targets.md").read_text(encoding="utf-8")
    for t in TARGETS:
        assert t.metric in doc and t.text() in doc, t.metric
    assert verdict({"nothing": {}}) == [] and dedupe({"a": {"x": 1}, "b": {"x": 2}}) == {"a": {}, "b": {"x": 2}}


def test_progress_shares_follow_the_measured_step_seconds():
    """Each demo part gets the progress share its measured seconds give it (so the ETA holds steady), the
    shares tile [0, 1] in pipeline order, and a size without measurements splits equally."""
    from app.demo.pipeline import STEP_SECONDS, progress_bounds

    keys = ["ingest", "calibration", "tracking", "reconstruction", "corpus", "learning", "review"]
    b = progress_bounds("demo", keys)
    secs = STEP_SECONDS["demo"]
    total = sum(secs[k] for k in ["generate", *keys])
    assert b["generate"][0] == 0.0 and abs(b["review"][1] - 1.0) < 1e-12
    for prev, k in zip(["generate", *keys], keys):
        assert b[k][0] == b[prev][1]
    for k in ["generate", *keys]:
        assert abs((b[k][1] - b[k][0]) - secs[k] / total) < 1e-12
    eq = progress_bounds("full", keys)
    assert all(abs((hi - lo) - 1 / 8) < 1e-12 for lo, hi in eq.values())
