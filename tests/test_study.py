"""d′ against the thesis' published tables, corrections, response scoring."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from scipy.stats import norm

from geometry.errors import InputError
from learning import study as S


def test_thesis_tables():
    a = S.d_prime_from_rates(0.44, 0.35)          # Tables 6.11-6.12 (published d' 0.241)
    assert a["d_prime"] == pytest.approx(0.24, abs=0.01)
    assert a["correction"] == "none"
    b = S.d_prime_from_rates(0.36, 0.29)          # Tables 8.10-8.11 (published d' 0.192)
    assert b["d_prime"] == pytest.approx(0.19, abs=0.01)
    assert b["z_hit"] == pytest.approx(-0.358, abs=0.01)
    assert b["z_false_alarm"] == pytest.approx(-0.553, abs=0.01)
    assert b["d_prime"] == pytest.approx(norm.ppf(0.36) - norm.ppf(0.29))


def test_extreme_rates_are_finite():
    d = S.d_prime_from_rates(1.0, 0.0, n_signal=20, n_noise=20)
    assert np.isfinite(d["d_prime"]) and d["correction"].startswith("log-linear")
    assert d["hit_rate"] == pytest.approx(20.5 / 21) and d["false_alarm_rate"] == pytest.approx(0.5 / 21)
    assert np.isfinite(S.d_prime_from_rates(1.0, 0.5)["d_prime"])
    with pytest.raises(InputError):
        S.d_prime_from_rates(1.2, 0.3)


def test_preference_table_8_13():
    rates = {"hit": 0.36, "miss": 0.64, "false_alarm": 0.29, "correct_reject": 0.71}
    p = S.preference(rates)
    assert p["truth"] == pytest.approx(0.535) and p["prediction"] == pytest.approx(0.465)
    rows = S.preference_table(rates)
    assert rows[-1]["method"] == "this study" and len(rows) == 4


def test_build_and_score_csv(tmp_path):
    trials = S.build_study(["r1.mp4", "r2.mp4"], ["f1.mp4", "f2.mp4"], seed=3, repeats=5)
    assert len(trials) == 20 and sorted({t["trial"] for t in trials}) == list(range(1, 21))
    assert trials == S.build_study(["r1.mp4", "r2.mp4"], ["f1.mp4", "f2.mp4"], seed=3, repeats=5)
    kinds = [t["kind"] for t in trials]
    assert kinds != sorted(kinds)      # shuffled
    S.save_study(tmp_path / "study.json", trials, seed=3)
    assert S.load_study(tmp_path / "study.json")["trials"] == trials
    # a participant who answers "fake" to every fake and half the reals
    rows = []
    n_real = 0
    for t in trials:
        if t["kind"] == "fake":
            resp = "fake"
        else:
            resp = "fake" if n_real % 2 == 0 else "real"
            n_real += 1
        rows.append({"participant": "p1", **t, "response": resp, "seconds": 1.0})
    path = tmp_path / "responses.csv"
    S.write_responses(path, rows)
    got = S.score_counts(S.count_responses(S.read_responses(path)))
    assert got["counts"] == {"hits": 10, "misses": 0, "false_alarms": 5, "correct_rejects": 5}
    assert got["hit_rate"] == pytest.approx(10.5 / 11)       # corrected because the hit rate was 1
    assert np.isfinite(got["d_prime"])


def test_bad_csv(tmp_path):
    p = tmp_path / "bad.csv"
    with open(p, "w", newline="") as fh:
        csv.writer(fh).writerows([["kind", "answer"], ["real", "fake"]])
    with pytest.raises(InputError, match="kind"):
        S.read_responses(p)
    with open(p, "w", newline="") as fh:
        csv.writer(fh).writerows([["kind", "response"], ["real", "maybe"]])
    with pytest.raises(InputError, match="line 2"):
        S.read_responses(p)


def test_cli_score_rates_and_csv(tmp_path, capsys):
    import json

    from app.cli import main

    assert main(["study", "score", "--hit-rate", "0.44", "--false-alarm-rate", "0.35", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["d_prime"] == pytest.approx(0.24, abs=0.01)
    assert set(out) >= {"d_prime", "z_hit", "z_false_alarm"}
    assert main(["study", "score", "--hit-rate", "0.36", "--false-alarm-rate", "0.29", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["d_prime"] == pytest.approx(0.19, abs=0.01)
    assert main(["study", "score", "--hit-rate", "1.0", "--false-alarm-rate", "0.0", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)["d_prime"]
    assert np.isfinite(d) and d > 3
    # build -> respond -> score through the CLI
    for name in ("r1.mp4", "f1.mp4"):
        (tmp_path / name).write_bytes(b"x")
    assert main(["study", "build", "--real", str(tmp_path / "r1.mp4"), "--fake", str(tmp_path / "f1.mp4"),
                 "--repeats", "4", "--out", str(tmp_path / "study.json")]) == 0
    trials = S.load_study(tmp_path / "study.json")["trials"]
    assert {t["stimulus"] for t in trials} == {"r1.mp4", "f1.mp4"}
    rows = [{**t, "response": "fake" if t["kind"] == "fake" else ("fake" if i % 2 else "real")}
            for i, t in enumerate(trials)]
    S.write_responses(tmp_path / "resp.csv", rows)
    capsys.readouterr()
    assert main(["study", "score", str(tmp_path / "resp.csv"), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["counts"]["hits"] == 4 and got["counts"]["misses"] == 0
    assert main(["study", "score"]) == 1
