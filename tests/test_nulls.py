"""Null baselines reproduce the statistics they claim, and permutation p-values behave."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from learning import metrics as M
from learning import nulls as N


def _ar_motion(n: int, rng: np.random.Generator, a: float = 0.97, scale=(3.0, 5.0, 2.0)) -> np.ndarray:
    """Smooth AR(1) motion with per-axis scale (deg)."""
    e = rng.standard_normal((n, 3)) * scale
    return signal.lfilter([1 - a], [1, -a], e, axis=0) * 4


def test_smooth_random_matches_spectrum_and_variance():
    rng = np.random.default_rng(0)
    ref = [_ar_motion(600, rng, a=0.9) + [1.0, -2.0, 0.5] for _ in range(12)]
    fac = N.NullFactory(ref, fps=59.94, seed=1)
    xs = [fac.make("smooth_random", np.zeros((600, 3)), []) for _ in range(12)]
    x = np.concatenate(xs)
    st = N.reference_stats(ref)
    assert np.allclose(x.mean(0), st["mean"], atol=0.35 * st["std"].max())
    assert np.allclose(x.std(0), st["std"], rtol=0.15)
    # same spectral shape: same spectral centroid per axis, far below white noise's (0.25 cycles/frame)
    f, p_ref = N.reference_psd(ref)
    _, p_x = N.reference_psd(xs)
    cen_ref = (f[:, None] * p_ref).sum(0) / p_ref.sum(0)
    cen_x = (f[:, None] * p_x).sum(0) / p_x.sum(0)
    assert np.allclose(cen_x, cen_ref, rtol=0.2) and cen_ref.max() < 0.1
    # and it is not white noise: the lag-1 autocorrelation is as high as the reference's
    ac = np.corrcoef(x[1:, 1], x[:-1, 1])[0, 1]
    assert ac == pytest.approx(np.corrcoef(ref[0][1:, 1], ref[0][:-1, 1])[0, 1], abs=0.05)


def test_other_nulls():
    rng = np.random.default_rng(2)
    ref = [_ar_motion(300, rng) for _ in range(3)]
    fac = N.NullFactory(ref, fps=60.0, seed=0)
    truth = _ar_motion(250, rng)
    other = _ar_motion(100, rng)
    assert np.array_equal(fac.make("time_reversed", truth, []), truth[::-1])
    mp = fac.make("mean_pose", truth, [])
    assert np.allclose(mp, N.reference_stats(ref)["mean"])
    ou = fac.make("other_utterance", truth, [other])
    assert ou.shape == truth.shape and np.array_equal(ou[:100], other)
    assert np.array_equal(ou[100:200], other[::-1])   # mirrored extension, no jump
    s = fac.make("sinusoid_1hz", truth, [])
    assert s[0, 0] == pytest.approx(s[60, 0]) and s.shape == truth.shape  # period 1 s at 60 fps
    r = fac.make("linear_ramp", truth, [])
    assert np.all(np.diff(r[:, 0]) > 0)
    with pytest.raises(KeyError):
        fac.make("nope", truth, [])


def test_margin():
    m = N.margin(0.8, {"a": 0.5, "b": 0.7, "c": float("nan")}, higher_is_better=True)
    assert m["best_null"] == "b" and m["margin"] == pytest.approx(0.1)
    m = N.margin(2.0, {"a": 3.0, "b": 2.5}, higher_is_better=False)
    assert m["best_null"] == "b" and m["margin"] == pytest.approx(0.5)


def test_permutation_p_values():
    rng = np.random.default_rng(3)
    truths = [_ar_motion(200, rng) for _ in range(5)]
    good = [t + rng.standard_normal(t.shape) * 0.3 for t in truths]
    bad = [_ar_motion(200, rng) for _ in range(5)]

    def pooled_cca(ts, ps):
        return M.cca_pooled(ts, ps)["r"]

    pg = N.pairing_permutation_p(truths, good, pooled_cca, higher_is_better=True)
    pb = N.pairing_permutation_p(truths, bad, pooled_cca, higher_is_better=True)
    assert pg["permutations"] == 119 and pg["p"] == pytest.approx(1 / 120)
    assert pb["p"] > 0.05

    def r1(t, p):
        return M.cca_score(p, t)["r"]

    assert N.circular_shift_p(truths[0], good[0], r1, fps=60.0) < 0.05


@pytest.mark.parametrize("k", [1, 2, 7])
def test_no_null_is_ever_the_truth(k):
    from learning.evaluate import Pair, evaluate_pairs

    rng = np.random.default_rng(10 + k)
    pairs = []
    for i in range(k):
        t = _ar_motion(int(rng.integers(150, 260)), rng)
        pairs.append(Pair(uid=f"u{i}", truth=t, pred=t + rng.normal(scale=0.5, size=t.shape), subject="A"))
    res = evaluate_pairs(pairs, fps=59.94)
    names = set(res["summary"]["nulls"])
    assert names == set(N.SINGLE_NULL_NAMES if k == 1 else N.NULL_NAMES)
    for name, v in res["summary"]["nulls"].items():
        assert v["rmse_deg"] > 0.5, name              # never zero error
        assert v["cca_pooled"] < 0.999, name           # and never a perfect correlation
    for u in res["utterances"]:
        assert all(m["rmse_deg"] > 0.5 for m in u["nulls"].values())
    small = res["small_sample"]
    assert small is not None and small["n_utterances"] == k and small["n_frames"] == res["n_frames"]
    assert any(n.startswith("small sample") for n in res["notes"])


def test_circular_shift_moves_at_least_a_quarter():
    rng = np.random.default_rng(4)
    x = np.arange(200.0)[:, None] * [1.0, 2.0, 3.0]
    for _ in range(50):
        y = N.circular_shift(x, rng)
        shift = int(np.argmin(np.abs(y[:, 0])))  # where frame 0 went
        assert 50 <= shift <= 150 and np.array_equal(np.roll(y, -shift, axis=0), x)


def test_a_null_equal_to_the_truth_is_left_out():
    from learning.evaluate import Pair, evaluate_pairs

    flat = np.ones((120, 3)) * [1.0, 2.0, 3.0]  # a motionless head: mean pose, reversal, shift all reproduce it
    moving = _ar_motion(120, np.random.default_rng(5))
    res = evaluate_pairs([Pair("still", flat, flat + 0.1), Pair("moving", moving, moving)], fps=59.94)
    assert "time_reversed" not in res["summary"]["nulls"]
    assert any("time_reversed left out" in n for n in res["notes"])
