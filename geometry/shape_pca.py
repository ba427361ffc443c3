"""PCA of facial deformations (head frame), per subject: a compact whitened face-motion parameterisation.

A shape (M, 3) is flattened to 3M values. The model keeps K components (8 by default, as thesis §8.2);
coefficients are whitened (divided by each component's standard deviation), so every value is in
standard-deviation units. Frames with any NaN point are left out of the fit and map to NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.errors import InputError


@dataclass
class ShapePCA:
    """mean (3M,), components (K, 3M) orthonormal rows, std (K,) per-component std (mm), explained (K,)
    fraction of total variance per component, n_points M."""

    mean: np.ndarray
    components: np.ndarray
    std: np.ndarray
    explained: np.ndarray
    n_points: int

    @property
    def variance_kept(self) -> float:
        """Fraction of the deformation variance the kept components explain."""
        return float(self.explained.sum())

    def transform(self, shapes: np.ndarray) -> np.ndarray:
        """Whitened coefficients (..., K) of shapes (..., M, 3); NaN where a shape has a missing point."""
        x = np.asarray(shapes, float).reshape(np.shape(shapes)[:-2] + (-1,)) - self.mean
        return (x @ self.components.T) / self.std

    def inverse(self, coeffs: np.ndarray) -> np.ndarray:
        """Shapes (..., M, 3) from whitened coefficients (..., K)."""
        x = (np.asarray(coeffs, float) * self.std) @ self.components + self.mean
        return x.reshape(x.shape[:-1] + (self.n_points, 3))

    def reconstruction_rms_mm(self, shapes: np.ndarray) -> float:
        """RMS point error (mm) of shapes after projection onto the model and back (complete frames only)."""
        shapes = np.asarray(shapes, float)
        rec = self.inverse(self.transform(shapes))
        d2 = np.sum((rec - shapes) ** 2, axis=-1)
        ok = np.isfinite(d2).all(-1)
        return float(np.sqrt(d2[ok].mean())) if ok.any() else float("nan")


def fit(deformations: np.ndarray, n_components: int = 8) -> ShapePCA:
    """Fit a PCA model to deformations (T, M, 3) in mm; raises InputError with too few complete frames."""
    d = np.asarray(deformations, float)
    if d.ndim != 3 or d.shape[-1] != 3:
        raise InputError(f"deformations must be T x M x 3, got shape {d.shape}")
    T, M, _ = d.shape
    x = d.reshape(T, -1)
    x = x[np.isfinite(x).all(1)]
    if x.shape[0] < 2:
        raise InputError(f"shape PCA needs at least 2 complete frames, got {x.shape[0]} of {T}",
                         hint="reconstruct more frames or fix missing points first")
    k = int(min(n_components, x.shape[0] - 1, x.shape[1]))
    mean = x.mean(0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    var = s ** 2 / (x.shape[0] - 1)
    total = var.sum()
    std = np.sqrt(var[:k])
    std = np.where(std > 0, std, 1.0)
    explained = var[:k] / total if total > 0 else np.zeros(k)
    return ShapePCA(mean, vt[:k], std, explained, M)
