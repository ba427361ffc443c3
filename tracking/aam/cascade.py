"""Learn the AAM's fitting cascade at build time: supervised descent on the project-out residual.

Each training face is started from several perturbed shapes (a random similarity of a few per cent of the
face size, half of them also with the non-rigid shape pulled towards the mean, as a detector start has it).
At each stage the fitter's own residual e (the contrast-normalised warp minus the mean appearance, with the
appearance subspace projected out, as in project-out cascaded regression) is measured at every current
shape, and the step to the truth's parameters is ridge-regressed on it over all samples, dp = R e + bias
(dual form: the samples' Gram matrix, not the pixels'). The training shapes are moved by the learnt step
and the next stage learns from where they land; stages run coarse to fine. Fitting costs one
matrix-vector product per stage, like a project-out iteration.
(Measured on 87 real AFW faces, model from 250: a learnt Jacobian with Gauss-Newton steps, e = c + J dp,
reached NME 0.12 at best; the regression 0.044.)
"""

from __future__ import annotations

import numpy as np

from tracking.aam.model import AAM, CascadeStage, apply_affine


def start_shapes(truth_c: np.ndarray, mean_c: np.ndarray, n_starts: int, sigma: tuple[float, float],
                 rng: np.random.Generator) -> np.ndarray:
    """Perturbed starts (N * n_starts, n, 2) around canvas truths (N, n, 2).

    Each start is moved by a random similarity of sigma[0] to sigma[1] of the face size; odd ones also have
    their non-rigid shape pulled part of the way to the mean, as a detector start has it. (Measured on the
    AFW folds: wider starts, up to 12 % and the whole way to the mean, or the mean upright in the image,
    fitted detection starts a little better, 0.112 -> 0.101, but 5 % starts worse, 0.0475 -> 0.050.)
    """
    from tracking.aam.fit import perturb

    out = []
    for t in truth_c:
        for k in range(n_starts):
            base = t if k % 2 == 0 else t + rng.uniform(0, 1) * (_aligned(mean_c, t) - t)
            out.append(perturb(base, rng.uniform(*sigma), rng))
    return np.stack(out)


def _aligned(mean: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The mean shape moved onto `target` by the least-squares similarity."""
    from tracking.aam.model import normalising_similarity

    return apply_affine(normalising_similarity(mean, target), mean)


def train(model: AAM, canvases: list, truths: np.ndarray, stages: tuple[int, ...], n_starts: int = 4,
          sigma: tuple[float, float] = (0.02, 0.09), ridge: float = 3.0, seed: int = 0,
          max_samples: int = 2000) -> list[CascadeStage]:
    """Cascade stages for `model` from canvases [(level features, A)] and image-px truths (N, n, 2).

    stages[lv]: how many stages to learn at level lv (finest first); ridge: the regression's penalty as a
    fraction of the mean residual energy (3 measured best on real faces: 0.01 -> NME 0.100, 0.1 -> 0.063,
    1 -> 0.046, 3 -> 0.044, 10 -> 0.050); each stage regresses from at most max_samples starts.
    """
    from tracking.aam.fit import Fitter

    rng = np.random.default_rng(seed)
    n_starts = max(2, min(n_starts, -(-max_samples // len(truths))))  # ~max_samples samples in all, 2+ a face
    fitter = Fitter(model, cascade=False)
    truth_c = np.stack([apply_affine(A, t) for (_, A), t in zip(canvases, truths, strict=True)])
    owner = np.repeat(np.arange(len(truths)), n_starts)
    cur = start_shapes(truth_c, model.mean_shape, n_starts, sigma, rng)
    Q = model.basis()
    n = model.n_points
    out: list[CascadeStage] = []
    for lv in range(model.n_levels - 1, -1, -1):
        f = 2.0 ** lv
        s0 = model.level_shape(lv).ravel()
        p_true = (truth_c[owner].reshape(len(owner), -1) / f - s0) @ Q
        p = (cur.reshape(len(owner), -1) / f - s0) @ Q
        for _ in range(stages[lv] if lv < len(stages) else 0):
            E = residuals(fitter, lv, canvases, owner, (s0 + p @ Q.T).reshape(-1, n, 2))
            R, bias = _stage(E, p - p_true, ridge, max_samples, rng)
            p = p + E @ R.T.astype(np.float64) + bias
            out.append(CascadeStage(lv, R.astype(np.float32), bias.astype(np.float32)))
        cur = (s0 + p @ Q.T).reshape(-1, n, 2) * f
    return out


def residuals(fitter, level: int, canvases: list, owner: np.ndarray, shapes: np.ndarray) -> np.ndarray:
    """The fitter's project-out residual (M, P*C) float32 of each sample's canvas at its level shape."""
    first = fitter.residual(level, canvases[owner[0]][0][level], shapes[0])[0]
    E = np.empty((len(owner), len(first)), np.float32)
    for j, (i, s) in enumerate(zip(owner, shapes, strict=True)):
        E[j] = fitter.residual(level, canvases[i][0][level], s)[0]
    return E


def _stage(E: np.ndarray, delta: np.ndarray, ridge: float, max_samples: int,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(R, bias) of one stage by ridge regression of the step -delta on E (dual form, <= max_samples rows)."""
    rows = rng.choice(len(E), max_samples, replace=False) if len(E) > max_samples else np.arange(len(E))
    Es, target = E[rows], -delta[rows]
    e_mean, t_mean = Es.mean(0), target.mean(0)
    Ec = Es - e_mean
    K = (Ec @ Ec.T).astype(np.float64)
    K += ridge * np.trace(K) / len(K) * np.eye(len(K))
    alpha = np.linalg.solve(K, target - t_mean)  # (M, k)
    R = (alpha.T.astype(np.float32) @ Ec).astype(np.float64)  # (k, D)
    return R, t_mean - R @ e_mean.astype(np.float64)
