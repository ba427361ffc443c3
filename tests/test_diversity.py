"""learning.diversity against hand-built truths: spread of known noise, Fréchet distance by scipy's sqrtm;
the CVAE's free-bits KL; one model registry for CLI, GUI and training."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import torch

from learning import diversity as D
from learning.evaluate import Pair, evaluate_pairs

FPS = 60.0


def _truths(rng: np.random.Generator, n_utts: int = 6, frames: int = 240) -> list[np.ndarray]:
    """Smooth random rotations (deg) of a few utterances."""
    t = np.arange(frames) / FPS
    return [np.stack([a * np.sin(2 * np.pi * f * t + p) for a, f, p in rng.uniform([1, 0.3, 0], [4, 1.5, 6], (3, 3))],
                     axis=1) for _ in range(n_utts)]


def _frechet_scipy(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance of two Gaussians fitted to rows, the textbook way (scipy.linalg.sqrtm)."""
    ma, mb = a.mean(0), b.mean(0)
    Sa, Sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    root = scipy.linalg.sqrtm(Sa @ Sb).real
    return float(((ma - mb) ** 2).sum() + np.trace(Sa + Sb - 2 * root))


def test_spread_of_known_noise_and_truth_std():
    rng = np.random.default_rng(0)
    truths = _truths(rng)
    sigma_deg = 0.7
    samples = [t[None] + rng.normal(0, sigma_deg, (50, *t.shape)) for t in truths]
    out = D.spread(truths, [s[0] for s in samples], samples, FPS)
    expected_truth = np.mean([t.std(axis=0).mean() for t in truths])
    assert out["truth_std_deg"] == pytest.approx(expected_truth, rel=1e-12)
    assert out["sample_std_deg"] == pytest.approx(sigma_deg, rel=0.05)
    assert out["spread_ratio"] == pytest.approx(sigma_deg / expected_truth, rel=0.05)


def test_frechet_matches_scipy_and_orders_plausibility():
    rng = np.random.default_rng(1)
    truths = _truths(rng)
    gen = [t * 0.3 + rng.normal(0, 0.2, t.shape) for t in truths]
    ft, fg = D.pose_velocity_features(truths, FPS), D.pose_velocity_features(gen, FPS)
    scale = ft.std(axis=0)
    assert D.frechet_pose_velocity(truths, gen, FPS) == pytest.approx(_frechet_scipy(ft / scale, fg / scale),
                                                                      rel=1e-6, abs=1e-9)
    assert D.frechet_pose_velocity(truths, truths, FPS) == pytest.approx(0.0, abs=1e-9)
    damped = [t * 0.1 for t in truths]                      # near-constant motion: far from the truth
    assert D.frechet_pose_velocity(truths, damped, FPS) > D.frechet_pose_velocity(truths, [t * 0.9 for t in truths],
                                                                                  FPS)


def test_evaluate_pairs_reports_diversity_for_samples_and_points():
    rng = np.random.default_rng(2)
    truths = [np.hstack([t, rng.normal(0, 1, (len(t), 3))]) for t in _truths(rng)]
    samples = [t[None] + rng.normal(0, 0.5, (8, *t.shape)) for t in truths]
    pairs = [Pair(f"u{i}", t, s[0], subject="A", samples=s) for i, (t, s) in enumerate(zip(truths, samples))]
    d = evaluate_pairs(pairs, fps=FPS)["summary"]["diversity"]
    assert d["sample_std_deg"] == pytest.approx(D.sample_std_deg(samples), rel=1e-12)
    mean_rmse = np.sqrt(np.mean(np.concatenate([(t[:, :3] - s.mean(0)[:, :3]) ** 2 for t, s in zip(truths, samples)])))
    assert d["rmse_deg_sample_mean"] == pytest.approx(mean_rmse, rel=1e-9)
    sq = [((t[None, :, :3] - s[..., :3]) ** 2).ravel() for t, s in zip(truths, samples)]
    per = np.sqrt(np.mean(np.concatenate(sq)))
    assert d["rmse_deg_per_sample"] == pytest.approx(per, rel=1e-9)
    point = evaluate_pairs([Pair(p.uid, p.truth, p.pred, "A") for p in pairs], fps=FPS)["summary"]["diversity"]
    assert point["sample_std_deg"] == 0.0 and point["frechet_pose_velocity"] > 0


def test_free_bits_floor_the_kl_and_stop_its_pull():
    from learning.models.cvae import kl_divergence
    from learning.train import Objective

    torch.manual_seed(0)
    mu = (0.1 * torch.randn(4, 6)).requires_grad_()
    logvar = torch.zeros(4, 6, requires_grad=True)
    mask = torch.ones(4, 50, dtype=torch.bool)
    mask[0, 30:] = False                                  # one padded window
    plain = Objective({"model": "cvae", "kl_weight": 1.0, "kl_warmup_epochs": 0}, [6], "main")
    kl = plain.kl_sum(mu, logvar, mask, 6).detach()
    elems = mask.sum(1) * 6.0
    expected = (kl_divergence(mu, logvar) * elems.mean() / elems).sum().detach()
    assert float(kl) == pytest.approx(float(expected), rel=1e-6)
    free = Objective({"model": "cvae", "kl_weight": 1.0, "kl_free_bits": 0.5}, [6], "main")
    fb = free.kl_sum(mu, logvar, mask, 6)
    assert float(fb) == pytest.approx(0.5 * 4 * 6)       # every dimension under the floor: floor × windows × dims
    fb.backward()
    assert float(mu.grad.abs().max()) == 0.0             # ... and no pull towards the prior


def test_one_model_registry_feeds_cli_and_gui_without_torch():
    from learning.models import registry

    root = Path(__file__).resolve().parents[1]
    code = ("import sys; from app.commands import train as t; import argparse; p = argparse.ArgumentParser();"
            "t.add_arguments(p); a = [x for x in p._actions if x.dest == 'model'][0];"
            "print(','.join(a.choices)); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                         env={"PYTHONPATH": str(root), "PATH": ""}, check=True).stdout.split()
    assert out == [",".join(registry.names()), "False"]
    pytest.importorskip("PySide6")
    from app.gui.panels import training as panel

    assert list(panel.MODELS) == registry.names()
    assert panel.MODELS["cvae"] == registry.kind("cvae").label


def test_energy_score_matches_numpy_and_prefers_calibrated_spread():
    from learning.train import energy_score_sum

    rng = np.random.default_rng(3)
    s, y = rng.normal(size=(4, 3, 10, 2)), rng.normal(size=(3, 10, 2))
    mask = np.ones((3, 10), bool)
    mask[1, 6:] = False
    def d(a: np.ndarray, c: np.ndarray, v: np.ndarray) -> float:
        """RMS difference over the valid steps."""
        return float(np.sqrt(((a[v] - c[v]) ** 2).mean()))

    expected = 0.0
    for b in range(3):
        v = mask[b]
        expected += np.mean([d(s[k, b], y[b], v) for k in range(4)]) - 0.5 * np.mean(
            [d(s[k, b], s[j, b], v) for k in range(4) for j in range(4) if k != j])
    got = energy_score_sum(torch.from_numpy(s), torch.from_numpy(y), torch.from_numpy(mask))
    assert float(got) == pytest.approx(expected, rel=1e-9)

    truth = torch.from_numpy(rng.normal(size=(400, 20, 3)))     # truth ~ N(0, 1) around a zero mean
    ones = torch.ones(400, 20, dtype=torch.bool)
    noise = torch.from_numpy(rng.normal(size=(8, 400, 20, 3)))
    score = {sd: float(energy_score_sum(sd * noise, truth, ones)) for sd in (0.0, 0.5, 1.0, 2.0)}
    assert min(score, key=score.get) == 1.0                  # neither collapsed nor over-dispersed wins
