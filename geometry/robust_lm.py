"""Levenberg-Marquardt for sparse least-squares problems of moderate width, with a soft-L1 robust loss.

Bundle adjustments have tall Jacobians (two residuals per corner per view) that are sparse, but few enough
unknowns (six per board pose, a few per camera) that the normal matrix JᵀWJ fits in memory as a dense
square. Solving that with a Cholesky factorisation per step is exact and takes milliseconds, where scipy's
exact trust-region solver takes an SVD of the whole dense Jacobian (minutes for a few hundred views) and its
iterative one stops short of the optimum. The robust loss is handled by iteratively reweighted least
squares: soft-L1 cost ρ(z) = 2(√(1+z) − 1) with z = (r/f)², weights ρ'(z) = 1/√(1+z).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse


@dataclass
class LMResult:
    """Solution, final residuals, iterations and why it stopped."""

    x: np.ndarray
    fun: np.ndarray
    iterations: int
    converged: bool


def soft_l1_cost(r: np.ndarray, f_scale: float) -> float:
    """0.5 Σ f² ρ((r/f)²): the cost scipy's least_squares minimises with loss='soft_l1'."""
    z = (r / f_scale) ** 2
    return float(0.5 * f_scale ** 2 * np.sum(2.0 * (np.sqrt(1.0 + z) - 1.0)))


def robust_lm(fun: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], scipy.sparse.spmatrix],
              x0: np.ndarray, *, f_scale: float = 1.0, max_iter: int = 50, ftol: float = 1e-10,
              xtol: float = 1e-10) -> LMResult:
    """Minimise the soft-L1 cost of fun(x) from x0; jac(x) returns the (sparse) Jacobian of fun at x.

    Damping is Marquardt's (λ · diag(JᵀWJ)), so parameters of different units (radians, mm, px) need no
    scaling. Deterministic: no randomness, one factorisation per tried step.
    """
    x = np.asarray(x0, float).copy()
    r = fun(x)
    cost = soft_l1_cost(r, f_scale)
    lam = 1e-3
    converged = False
    iterations = 0
    while iterations < max_iter:
        iterations += 1
        J = scipy.sparse.csr_matrix(jac(x))
        w = 1.0 / np.sqrt(1.0 + (r / f_scale) ** 2)
        Jw = J.multiply(w[:, None]).tocsr()
        A = (J.T @ Jw).toarray()
        g = Jw.T @ r
        d = np.maximum(np.diag(A), 1e-12)
        improved = False
        for _ in range(12):
            try:
                dx = -scipy.linalg.solve(A + lam * np.diag(d), g, assume_a="pos", check_finite=False)
            except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
                lam *= 10.0
                continue
            x_new = x + dx
            r_new = fun(x_new)
            cost_new = soft_l1_cost(r_new, f_scale)
            if np.isfinite(cost_new) and cost_new <= cost:
                improved = True
                break
            lam *= 4.0
        if not improved:
            converged = True  # no step lowers the cost: at a minimum to working precision
            break
        small_step = np.linalg.norm(dx) <= xtol * (np.linalg.norm(x) + xtol)
        small_gain = cost - cost_new <= ftol * max(cost, 1e-300)
        x, r, cost = x_new, r_new, cost_new
        lam = max(lam / 3.0, 1e-12)
        if small_step or small_gain:
            converged = True
            break
    return LMResult(x, r, iterations, converged)
