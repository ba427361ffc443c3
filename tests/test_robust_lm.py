"""The sparse robust Levenberg-Marquardt against scipy's least_squares on the same problems."""

from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.optimize import least_squares

from geometry.robust_lm import robust_lm, soft_l1_cost


def _problem(seed: int, outliers: bool):
    """Sum of exponentials fitted per block (block-sparse Jacobian), optionally with gross outliers."""
    rng = np.random.default_rng(seed)
    n_blocks, per = 20, 30
    t = np.linspace(0, 2, per)
    truth = np.column_stack([rng.uniform(0.5, 2, n_blocks), rng.uniform(0.2, 1.5, n_blocks)])
    y = truth[:, :1] * np.exp(-truth[:, 1:] * t) + rng.normal(0, 0.01, (n_blocks, per))
    if outliers:
        y[rng.random(y.shape) < 0.05] += 3.0

    def fun(x):
        p = x.reshape(n_blocks, 2)
        return (p[:, :1] * np.exp(-p[:, 1:] * t) - y).ravel()

    def jac(x):
        p = x.reshape(n_blocks, 2)
        e = np.exp(-p[:, 1:] * t)
        rows = np.arange(n_blocks * per)
        cols_a = np.repeat(np.arange(n_blocks) * 2, per)
        vals = np.concatenate([e.ravel(), (-p[:, :1] * t * e).ravel()])
        return scipy.sparse.csr_matrix((vals, (np.r_[rows, rows], np.r_[cols_a, cols_a + 1])),
                                       shape=(n_blocks * per, 2 * n_blocks))

    return fun, jac, np.full(2 * n_blocks, 1.0), truth.ravel()


def test_matches_scipy_soft_l1_solution():
    for outliers in (False, True):
        fun, jac, x0, truth = _problem(3, outliers)
        ours = robust_lm(fun, jac, x0, f_scale=0.05)
        ref = least_squares(fun, x0, jac=lambda x, jac=jac: jac(x).toarray(), loss="soft_l1", f_scale=0.05,
                            method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12)
        assert ours.converged
        assert np.allclose(ours.x, ref.x, atol=1e-5)
        assert soft_l1_cost(ours.fun, 0.05) <= ref.cost * (1 + 1e-6) + 1e-12  # the same cost, as low
        assert np.abs(ours.x - truth).max() < 0.05  # the robust loss shrugs off the outliers


def test_cost_is_scipy_soft_l1_cost():
    r = np.array([0.1, -2.0, 5.0])
    ref = least_squares(lambda x: r + 0 * x, np.zeros(1), loss="soft_l1", f_scale=0.5, max_nfev=1)
    assert np.isclose(soft_l1_cost(r, 0.5), ref.cost)
