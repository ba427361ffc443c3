"""Metrics against independent implementations and hand-computable cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from learning import metrics as M


def _related(n: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """x (n×3) and y (n×4) sharing one latent signal plus noise."""
    rng = np.random.default_rng(seed)
    z = rng.standard_normal(n)
    x = rng.standard_normal((n, 3)) + np.outer(z, [1.0, -0.5, 0.2])
    y = rng.standard_normal((n, 4)) + np.outer(z, [0.3, 0.8, 0.0, -1.0])
    return x, y


def test_cca_matches_sklearn():
    from sklearn.cross_decomposition import CCA

    x, y = _related()
    ours = M.cca_score(x, y)["r"]
    sk = CCA(n_components=1, max_iter=5000, tol=1e-12, scale=True).fit(x, y)
    u, v = sk.transform(x, y)
    theirs = np.corrcoef(u[:, 0], v[:, 0])[0, 1]
    assert ours == pytest.approx(abs(theirs), abs=1e-6)
    assert 0.3 < ours < 0.95


def test_cca_first_rho_is_projection_r_and_wilks_p():
    x, y = _related(seed=1)
    fit = M.cca_fit(x, y)
    u, v = fit.project(x, y)
    assert np.corrcoef(u, v)[0, 1] == pytest.approx(fit.rhos[0], abs=1e-10)
    # Bartlett's statistic by hand from all canonical correlations
    n, p, q = len(x), 3, 4
    chi2 = -(n - 1 - (p + q + 1) / 2) * np.log(1 - fit.rhos ** 2).sum()
    from scipy.stats import chi2 as chi2d
    assert M.wilks_bartlett_p(fit.rhos, n, p, q) == pytest.approx(chi2d.sf(chi2, p * q))
    # independent noise: not significant most of the time, and r far below the related case
    rng = np.random.default_rng(5)
    s = M.cca_score(rng.standard_normal((400, 3)), rng.standard_normal((400, 3)))
    assert s["r"] < 0.25


def test_cca_constant_and_duplicated_columns():
    rng = np.random.default_rng(2)
    y = rng.standard_normal((200, 3))
    const = np.ones((200, 3))
    assert M.cca_score(const, y)["r"] == 0.0
    # the same 1-D signal on 3 columns equals a 1-D CCA (thesis sinusoid test)
    u = np.sin(np.linspace(0, 12, 200))
    dup = np.stack([u, 2 * u + 1, -u], axis=1)
    assert M.cca_score(dup, y)["r"] == pytest.approx(M.cca_score(u, y)["r"], abs=1e-8)


def test_cca_three_ways_and_flattery():
    rng = np.random.default_rng(3)
    truths = [np.cumsum(rng.standard_normal((150, 3)), axis=0) for _ in range(6)]
    preds = [np.cumsum(rng.standard_normal((150, 3)), axis=0) for _ in range(6)]  # unrelated random walks
    per = np.mean([d["r"] for d in M.cca_per_utterance(truths, preds)])
    pooled = M.cca_pooled(truths, preds)["r"]
    loo = np.mean([d["r"] for d in M.cca_leave_one_out(truths, preds)])
    # fitting on each short smooth clip flatters unrelated motion far more than out-of-sample projections
    assert per > 0.5
    assert loo < per - 0.3
    assert pooled < per
    fixed = M.cca_fixed_projection(truths[:3], preds[:3], truths[3:], preds[3:])
    assert fixed["r"] < per


def test_rmse_raw_and_centred():
    t = np.zeros((10, 3))
    p = np.ones((10, 3)) * [1.0, 2.0, 2.0]
    per, overall = M.rmse(t, p)
    assert per.tolist() == [1.0, 2.0, 2.0] and overall == pytest.approx(np.sqrt(3.0))
    assert M.rmse(t, p, centred=True)[1] == pytest.approx(0.0)


def test_pearson_per_dim_matches_scipy():
    from scipy.stats import pearsonr

    x, y = _related(seed=4)
    r = M.pearson_per_dim(x, y[:, :3])
    for k in range(3):
        assert r[k] == pytest.approx(pearsonr(x[:, k], y[:, k])[0])
    assert M.pearson_p_value(float(r[0]), len(x)) == pytest.approx(pearsonr(x[:, 0], y[:, 0])[1])


def test_frechet_matches_scipy_sqrtm():
    rng = np.random.default_rng(6)
    a = rng.standard_normal((500, 4)) @ rng.standard_normal((4, 4))
    b = rng.standard_normal((400, 4)) @ rng.standard_normal((4, 4)) + 0.5
    ma, mb = a.mean(0), b.mean(0)
    Sa, Sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    ref = ((ma - mb) ** 2).sum() + np.trace(Sa + Sb - 2 * np.real(linalg.sqrtm(Sa @ Sb)))
    assert M.frechet_distance(a, b) == pytest.approx(ref, rel=1e-8)
    assert M.frechet_distance(a, a) == pytest.approx(0.0, abs=1e-8)


def test_shape_errors_and_pca_reconstruction():
    rng = np.random.default_rng(7)
    t = rng.standard_normal((5, 68, 3))
    p = t.copy()
    p[:, 50, 0] += 3.0   # one lip point 3 mm off in every frame
    assert M.landmark_error_mm(t, p) == pytest.approx(3.0 / 68)
    assert M.lip_vertex_error_mm(t, p) == pytest.approx(3.0)
    mean = rng.standard_normal(30)
    comps = np.linalg.qr(rng.standard_normal((30, 4)))[0].T  # orthonormal rows
    std = np.array([2.0, 1.0, 0.5, 0.1])
    a = rng.standard_normal((20, 4))
    d = M.pca_reconstruction_error_mm(a, a + [1.0, 0, 0, 0], mean, comps, std)
    # one whitened unit on component 0 = 2 mm along a unit vector spread over 30 coordinates
    assert d["rmse_mm"] == pytest.approx(np.sqrt(4.0 / 30))


def test_diversity_and_speed():
    s = np.zeros((3, 50, 3))
    s[1] += 1.0
    s[2] += 2.0
    # pairwise RMSEs 1, 2, 1
    assert M.diversity_across_samples(s) == pytest.approx(4.0 / 3)
    assert M.mean_pairwise_rmse(list(s)) == pytest.approx(4.0 / 3)
    fps = 60.0
    rot = np.zeros((61, 3))
    rot[:, 1] = np.linspace(0, 30, 61)   # yaw at 30 deg/s
    assert M.mean_angular_speed_deg_s(rot, fps) == pytest.approx(30.0, rel=1e-4)


def test_beat_alignment():
    fps, rate = 60.0, 16000
    t = np.arange(int(4 * rate)) / rate
    audio = np.zeros_like(t)
    onsets = [0.5, 1.5, 2.5, 3.5]
    for o in onsets:
        seg = (t >= o) & (t < o + 0.2)
        audio[seg] = np.sin(2 * np.pi * 200 * t[seg])
    found = M.audio_onsets_s(audio, rate, fps)
    assert np.allclose(found, onsets, atol=2.5 / fps)
    # nods that stop (speed minima) exactly on the onsets vs half a second away
    n = int(4 * fps)
    tt = np.arange(n) / fps
    rot_on = np.zeros((n, 3))
    rot_on[:, 0] = 5 * np.cos(2 * np.pi * (tt - 0.5))          # extremes (zero speed) at 0.5, 1.0, 1.5 ...
    ba_on = M.beat_alignment(M.motion_beats_s(rot_on, fps), found)
    rot_off = np.zeros((n, 3))
    rot_off[:, 0] = 5 * np.cos(2 * np.pi * (tt - 0.75))
    ba_off = M.beat_alignment(M.motion_beats_s(rot_off, fps), found)
    assert ba_on > 0.45 and ba_off < 0.1
