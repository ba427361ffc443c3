"""Evaluation engine and `headpose evaluate --truth --pred` on synthetic sequences with a known answer."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal

from app.cli import main
from learning.evaluate import Pair, compact, evaluate_pairs
from learning.nulls import NULL_NAMES

FPS = 59.94


def _motion(n: int, rng: np.random.Generator) -> np.ndarray:
    """Smooth 6-DoF motion: deg for rotation, mm for translation."""
    e = rng.standard_normal((n, 6)) * [3, 5, 2, 4, 4, 6]
    return signal.filtfilt(*signal.butter(2, 1.5 / (FPS / 2)), e, axis=0) * 4


def _pairs(rng, good: bool, k: int = 6) -> list[Pair]:
    out = []
    for i in range(k):
        t = _motion(int(rng.integers(200, 320)), rng)
        p = t + 0.3 * _motion(len(t), rng) if good else _motion(len(t), rng)
        out.append(Pair(uid=f"u{i}", truth=t, pred=p, subject="A"))
    return out


def test_good_predictor_beats_every_null_and_random_does_not():
    rng = np.random.default_rng(0)
    good = evaluate_pairs(_pairs(rng, True), fps=FPS)
    s = good["summary"]
    assert set(s["nulls"]) == set(NULL_NAMES)
    assert s["beats_every_null"]["cca_pooled"] and s["beats_every_null"]["rmse_deg"]
    assert s["margins"]["cca_pooled"]["margin"] > 0.3
    assert s["permutation"]["cca_pooled"]["p"] < 0.01
    bad = evaluate_pairs(_pairs(rng, False), fps=FPS)["summary"]
    assert not bad["beats_every_null"]["cca_pooled"]
    assert bad["permutation"]["cca_pooled"]["p"] > 0.01
    # chance is high per utterance (the point of the nulls), low pooled
    assert bad["smooth_random_cca_per_utterance"]["mean"] > 0.3
    assert bad["nulls"]["smooth_random"]["cca_pooled"] < bad["smooth_random_cca_per_utterance"]["mean"]


def test_time_reversed_null_is_scored_on_its_own_truth():
    rng = np.random.default_rng(1)
    res = evaluate_pairs(_pairs(rng, True, k=3), fps=FPS)
    u = res["utterances"][0]
    # time reversal keeps the variance, so its RMSE is about sqrt(2)·std unless the motion is symmetric
    assert u["nulls"]["time_reversed"]["rmse_deg"] > u["metrics"]["rmse_deg"]
    assert u["nulls"]["mean_pose"]["cca_per_utterance"] == 0.0   # a constant correlates with nothing


def test_lengths_within_tolerance_are_trimmed_and_reported():
    rng = np.random.default_rng(2)
    pairs = _pairs(rng, True, k=3)
    truth0 = np.asarray(pairs[0].truth)
    pairs[0].pred = pairs[0].pred[:-2]
    res = evaluate_pairs(pairs, fps=FPS)
    assert res["utterances"][0]["frames"] == len(truth0) - 2
    assert [u["trimmed_frames"] for u in res["utterances"]] == [2, 0, 0]
    assert any("2 trimmed" in n for n in res["notes"])
    # align end: the truth's first frames are dropped, so the score equals scoring the cut truth by hand
    pairs[0].pred = np.asarray(pairs[0].pred)
    end = evaluate_pairs(pairs, fps=FPS, align="end")["utterances"][0]["metrics"]["rmse_deg"]
    by_hand = float(np.sqrt(((truth0[2:, :3] - pairs[0].pred[:, :3]) ** 2).mean()))
    assert end == pytest.approx(by_hand)
    pairs[0].pred = pairs[0].pred[:-7]                 # 9 frames off: beyond max(5, 2 % of ~300)
    with pytest.raises(ValueError, match="tolerance of"):
        evaluate_pairs(pairs, fps=FPS)
    assert evaluate_pairs(pairs, fps=FPS, tolerance=9)["utterances"][0]["trimmed_frames"] == 9


def test_cli_trims_two_frames_and_refuses_fifty_against_two_hundred(tmp_path, capsys):
    rng = np.random.default_rng(12)
    t = _motion(200, rng)[:, :3]
    p = t + 0.3 * _motion(200, rng)[:, :3]
    np.savez(tmp_path / "t.npz", rotation=t)
    np.savez(tmp_path / "p.npz", rotation=p[:198])
    np.savez(tmp_path / "short.npz", rotation=p[:50])
    assert main(["evaluate", "--truth", str(tmp_path / "t.npz"), "--pred", str(tmp_path / "p.npz"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["utterances"][0]["trimmed_frames"] == 2 and out["utterances"][0]["frames"] == 198
    assert main(["evaluate", "--truth", str(tmp_path / "t.npz"), "--pred", str(tmp_path / "short.npz")]) == 1
    assert "tolerance of 5 frames" in capsys.readouterr().err


def test_verdict_line_and_plotted_nulls():
    from learning.evaluate import null_wins

    rng = np.random.default_rng(4)
    drawn: dict = {}
    res = evaluate_pairs(_pairs(rng, True, k=6), fps=FPS, keep_nulls=drawn)
    v = res["summary"]["verdict"]
    assert v["line"].startswith("beats every null on pooled CCA (+") and v["pass"]
    best = res["summary"]["margins"]["cca_pooled"]["best_null"]
    assert set(drawn[0]) == {f"best:{best}", "mean_pose", "smooth_random_lo", "smooth_random_hi"}
    assert (drawn[0]["smooth_random_lo"] <= drawn[0]["smooth_random_hi"]).all()
    assert np.ptp(drawn[0]["mean_pose"], axis=0).max() < 1e-9          # the mean pose is constant
    bad = evaluate_pairs(_pairs(rng, False, k=6), fps=FPS)
    assert bad["summary"]["verdict"]["line"].startswith("does not beat") and not bad["summary"]["verdict"]["pass"]
    assert any(null_wins(u) for u in bad["utterances"]) and not any(null_wins(u) for u in res["utterances"])


def test_cli_truth_pred_json(tmp_path, capsys):
    rng = np.random.default_rng(3)
    pairs = _pairs(rng, True, k=4)
    idx = np.concatenate([[p.uid] * len(p.truth) for p in pairs])
    truth = np.concatenate([p.truth for p in pairs])
    pred = np.concatenate([p.pred for p in pairs])
    np.savez(tmp_path / "t.npz", rotation=truth[:, :3], translation=truth[:, 3:], index=idx)
    np.savez(tmp_path / "p.npz", rotation=pred[:, :3], translation=pred[:, 3:], index=idx)
    assert main(["evaluate", "--truth", str(tmp_path / "t.npz"), "--pred", str(tmp_path / "p.npz"),
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["utterances"]) == 4
    m = out["utterances"][0]["metrics"]
    for key in ("rmse_deg", "rmse_deg_centred", "pearson_r", "cca_per_utterance", "rmse_mm"):
        assert key in m
    assert set(out["utterances"][0]["nulls"]) == set(NULL_NAMES)
    assert "cca_pooled" in out["summary"]
    assert all("cca_pooled" in v for v in out["summary"]["nulls"].values())
    # the engine and the file route agree
    direct = compact(evaluate_pairs(pairs, fps=FPS))
    assert out["summary"]["cca_pooled"] == pytest.approx(direct["summary"]["cca_pooled"])


def test_cli_bad_input(tmp_path, capsys):
    np.savez(tmp_path / "t.npz", rot=np.zeros((10, 3)))
    assert main(["evaluate", "--truth", str(tmp_path / "t.npz"), "--pred", str(tmp_path / "t.npz")]) == 1
    assert "rotation" in capsys.readouterr().err
    assert main(["evaluate", "--truth", str(tmp_path / "missing.npz"), "--pred", str(tmp_path / "t.npz")]) == 1


def test_cli_one_clip_has_no_perfect_null_and_says_the_sample_is_small(tmp_path, capsys):
    rng = np.random.default_rng(7)
    t = _motion(240, rng)
    p = t + 0.5 * _motion(240, rng)
    np.savez(tmp_path / "t.npz", rotation=t[:, :3], translation=t[:, 3:])
    np.savez(tmp_path / "p.npz", rotation=p[:, :3], translation=p[:, 3:])
    assert main(["evaluate", "--truth", str(tmp_path / "t.npz"), "--pred", str(tmp_path / "p.npz"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    nulls = out["summary"]["nulls"]
    assert "other_utterance" not in nulls and "circular_shift" in nulls
    assert min(v["rmse_deg"] for v in nulls.values()) > 1.0
    assert max(v["cca_pooled"] for v in nulls.values()) < 0.99
    assert out["small_sample"]["n_utterances"] == 1 and out["small_sample"]["n_frames"] == 240
    assert main(["evaluate", "--truth", str(tmp_path / "t.npz"), "--pred", str(tmp_path / "p.npz")]) == 0
    assert "WARNING: small sample: 1 utterance(s), 240 frames" in capsys.readouterr().out


@pytest.mark.parametrize("case, needle", [("nan", "NaN or inf"), ("one", "has 1 frame(s)"),
                                          ("short", "has 50 frames but its truth")])
def test_cli_refuses_nan_single_frame_and_length_mismatch(tmp_path, capsys, case, needle):
    rng = np.random.default_rng(8)
    t = _motion(200, rng)[:, :3]
    p = {"nan": np.where(np.arange(200)[:, None] == 70, np.nan, t), "one": t[:1], "short": t[:50]}[case]
    np.savez(tmp_path / "t.npz", rotation=t)
    np.savez(tmp_path / "p.npz", rotation=p)
    assert main(["evaluate", "--truth", str(tmp_path / "t.npz"), "--pred", str(tmp_path / "p.npz")]) == 1
    err = capsys.readouterr().err
    assert needle in err and "p.npz" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_report_warns_about_a_small_sample(tmp_path):
    from app.jobs.report import write_report

    rng = np.random.default_rng(9)
    one = evaluate_pairs(_pairs(rng, True, k=1), fps=FPS)
    text = write_report(tmp_path / "r.html", {"one clip": one}).read_text(encoding="utf-8")
    assert "Warning: small sample: 1 utterance(s)" in text and "circular_shift" in text
