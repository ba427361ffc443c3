"""Scoring a served study: the vectorised d′ equals the existing scorer (thesis numbers included), intervals,
per-rater d′ and flags, the rater order."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import norm

from app.study.responses import normalise_rater, rater_order
from learning import study as S
from learning.study_score import Trial, d_prime_counts, score_study, table_6_11


def test_vectorised_d_prime_is_the_existing_scorer():
    for h, ns, f, nn in itertools.product([0, 1, 7, 10], [10], [0, 3, 10], [10, 12]):
        want = S.score_counts(S.StudyCounts(h, ns - h, f, nn - f))
        got = d_prime_counts(np.array([h]), np.array([ns]), np.array([f]), np.array([nn]))
        assert got["d_prime"][0] == pytest.approx(want["d_prime"], abs=1e-12)
        assert bool(got["corrected"][0]) == want["correction"].startswith("log-linear")


def _trials(hits: int, n_sig: int, fas: int, n_noise: int, raters: int = 4) -> list[Trial]:
    """Answers spread over raters and utterances with exactly these totals."""
    out = []
    for i in range(n_sig):
        out.append(Trial(f"r{i % raters}", f"f{i}", "blstm", f"u{i % 10}", "fake" if i < hits else "real"))
    for i in range(n_noise):
        out.append(Trial(f"r{i % raters}", f"t{i}", "real", f"u{i % 10}", "fake" if i < fas else "real"))
    return out


def test_thesis_table_6_11_from_answers():
    s = score_study(_trials(44, 100, 35, 100), ["real", "blstm"], n_clips=50, n_boot=500)
    v = s["conditions"]["blstm"]
    assert v["counts"] == {"hits": 44, "misses": 56, "false_alarms": 35, "correct_rejects": 65}
    assert v["d_prime"] == pytest.approx(norm.ppf(0.44) - norm.ppf(0.35))     # 0.234 (thesis printed 0.241)
    assert v["d_prime"] == pytest.approx(S.d_prime_from_rates(0.44, 0.35)["d_prime"])
    rows = {r["row"]: r["blstm"] for r in s["table_6_11"]}
    assert rows["Correct Reject"] == pytest.approx(0.65) and rows["Miss"] == pytest.approx(0.56)
    assert rows["zH"] == pytest.approx(-0.151, abs=1e-3) and rows["zFA"] == pytest.approx(-0.385, abs=1e-3)
    for key in ("raters", "clips"):
        lo, hi = v["ci95"][key]
        assert lo < v["d_prime"] < hi and hi - lo < 1.5
    assert table_6_11(s["conditions"])[0]["row"] == "Correct Reject"


def test_perfect_rater_is_corrected_and_flags():
    t = [Trial("ace", f"f{i}", "m", f"u{i}", "fake", 2000, 1000) for i in range(5)]
    t += [Trial("ace", f"t{i}", "real", f"u{i}", "real", 2000, 1000) for i in range(5)]
    t += [Trial("lazy", c.clip, c.condition, c.utterance, "fake", 100, 1000) for c in t[:10]]
    s = score_study(t, ["real", "m"], n_clips=10, n_boot=200)
    r = {x["rater"]: x for x in s["raters"]}
    assert r["ace"]["d_prime"]["m"] == pytest.approx(norm.ppf(5.5 / 6) - norm.ppf(0.5 / 6))
    assert r["ace"]["flags"] == [] and r["ace"]["complete"]
    assert r["lazy"]["flags"] == ["always 'fake'", "faster than the clip"]
    pooled = s["conditions"]["m"]                         # hit rate 10/10: both rates corrected
    assert pooled["correction"].startswith("log-linear") and pooled["hit_rate"] == pytest.approx(10.5 / 11)


def test_rater_order_is_seeded_balanced_and_private():
    clips = [{"id": f"{c}{i}", "condition": c} for c in ("real", "a", "b") for i in range(4)]
    m = {"seed": 1, "clips": clips}
    o = rater_order(m, "p1")
    assert o == rater_order(m, "p1") and o != rater_order(m, "p2") and sorted(o) == sorted(c["id"] for c in clips)
    for k in range(4):                                    # every round of three holds one clip of each condition
        assert sorted(x[0] for x in o[3 * k:3 * k + 3]) == ["a", "b", "r"]
    assert normalise_rater(" P-07 ") == "p-07"
    assert normalise_rater("../x") is None and normalise_rater("") is None and normalise_rater(7) is None
