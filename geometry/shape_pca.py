"""PCA of facial deformations (head frame), per subject: a compact whitened face-motion parameterisation.

A shape (M, 3) is flattened to 3M values. The model keeps K components (8 by default, as thesis §8.2);
coefficients are whitened (divided by each component's standard deviation), so every value is in
standard-deviation units. Frames with any NaN point are left out of the fit and map to NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
        total_mm2, n = self.residual_sums(shapes)
        return float(np.sqrt(total_mm2 / n)) if n else float("nan")

    def residual_sums(self, shapes: np.ndarray) -> tuple[float, int]:
        """(sum of squared point errors mm^2, number of points) over complete frames after projection onto the
        model and back: summed take by take, they give the corpus RMS without holding the corpus."""
        shapes = np.asarray(shapes, float)
        rec = self.inverse(self.transform(shapes))
        d2 = np.sum((rec - shapes) ** 2, axis=-1)
        ok = np.isfinite(d2).all(-1)
        return float(d2[ok].sum()), int(d2[ok].size)


def _complete_rows(deformations: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Deformations (T, M, 3) mm flattened to (complete frames, 3M), with T and M (InputError if misshapen)."""
    d = np.asarray(deformations, float)
    if d.ndim != 3 or d.shape[-1] != 3:
        raise InputError(f"deformations must be T x M x 3, got shape {d.shape}")
    T, M, _ = d.shape
    x = d.reshape(T, -1)
    return x[np.isfinite(x).all(1)], T, M


def _check_count(n: int, total: int) -> None:
    """InputError when fewer than 2 complete frames are there to fit a PCA."""
    if n < 2:
        raise InputError(f"shape PCA needs at least 2 complete frames, got {n} of {total}",
                         hint="reconstruct more frames or fix missing points first")


def principal_axes(centred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The principal axes (rows, descending) and each axis' variance of centred rows (N, D), by one SVD: the
    one PCA of shapes, used by this module's fit and by the AAM's shape model (tracking/aam/build.py)."""
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    return vt, s ** 2 / max(len(centred) - 1, 1)


def fit(deformations: np.ndarray, n_components: int = 8) -> ShapePCA:
    """Fit a PCA model to deformations (T, M, 3) in mm; raises InputError with too few complete frames."""
    x, T, M = _complete_rows(deformations)
    _check_count(x.shape[0], T)
    k = int(min(n_components, x.shape[0] - 1, x.shape[1]))
    mean = x.mean(0)
    vt, var = principal_axes(x - mean)
    return _model(mean, vt[:k], var, M)


def _model(mean: np.ndarray, components: np.ndarray, var: np.ndarray, n_points: int) -> ShapePCA:
    """A ShapePCA from the kept components and every component's variance (descending, mm^2)."""
    k = len(components)
    total = var.sum()
    std = np.sqrt(var[:k])
    std = np.where(std > 0, std, 1.0)
    explained = var[:k] / total if total > 0 else np.zeros(k)
    return ShapePCA(mean, components, std, explained, n_points)


@dataclass
class RunningMoments:
    """Count, mean and centred scatter (D x D) of rows added chunk by chunk (Chan, Golub & LeVeque's pairwise
    update: stable when the mean is large against the spread), so statistics of a whole corpus never need
    its rows in memory at once."""

    count: int = 0
    mean: np.ndarray | None = None
    scatter: np.ndarray | None = None

    def update(self, x: np.ndarray) -> None:
        """Add rows x (N, D); an empty chunk changes nothing."""
        x = np.asarray(x, float)
        if not len(x):
            return
        n_b, mean_b = len(x), x.mean(0)
        scatter_b = (x - mean_b).T @ (x - mean_b)
        if self.count == 0:
            self.count, self.mean, self.scatter = n_b, mean_b, scatter_b
            return
        n = self.count + n_b
        delta = mean_b - self.mean
        self.scatter = self.scatter + scatter_b + np.outer(delta, delta) * (self.count * n_b / n)
        self.mean = self.mean + delta * (n_b / n)
        self.count = n


@dataclass
class ShapeStats:
    """Moments of complete deformation frames (3M values each), added take by take, and the PCA they give:
    memory is (3M)^2 whatever the number of takes."""

    n_points: int = 0
    frames_seen: int = 0
    moments: RunningMoments = field(default_factory=RunningMoments)

    @property
    def count(self) -> int:
        """Complete frames added."""
        return self.moments.count

    def update(self, deformations: np.ndarray) -> None:
        """Add one chunk of deformations (T, M, 3) mm; frames with a missing point are left out, as in fit."""
        x, T, M = _complete_rows(deformations)
        if self.n_points and M != self.n_points:
            raise InputError(f"deformations of {M} points added to shape statistics of {self.n_points}")
        self.n_points, self.frames_seen = M, self.frames_seen + T
        self.moments.update(x)

    def fit(self, n_components: int = 8) -> ShapePCA:
        """The PCA of every frame added (as `fit` on their concatenation, to rounding; the sign of each
        component is fixed so its largest-magnitude entry is positive); InputError with too few frames."""
        m = self.moments
        _check_count(m.count, self.frames_seen)
        k = int(min(n_components, m.count - 1, len(m.mean)))
        var, vec = np.linalg.eigh(m.scatter / (m.count - 1))
        order = np.argsort(var)[::-1]
        var, comps = np.maximum(var[order], 0.0), vec[:, order[:k]].T
        comps *= np.sign(comps[np.arange(k), np.abs(comps).argmax(1)])[:, None]
        return _model(m.mean.copy(), comps, var, self.n_points)
