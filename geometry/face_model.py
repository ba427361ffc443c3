"""A 3-D face model for monocular pose: a rigid reference, per-point stability and a shape PCA (head frame, mm).

Built from a `reference` (M, 3) and optionally `shapes` (N, M, 3), the subject's own head-frame shapes from
other sessions. The shapes are first brought onto the reference by iteratively reweighted rigid Procrustes
(each point weighs 1 / its motion variance, so the jaw and lips do not tilt the alignment), then their
deformations give a whitened shape PCA (the K leading components) and, per point, the variance that the PCA
leaves unexplained (skin slide, tracking noise of the source): the monocular fit weighs each point by it.

A model without shapes has no PCA; its points get a generic unexplained spread (`generic_spread_mm`).
Model files (.npz): `reference` M x 3 mm, optional `shapes` N x M x 3 mm; no pickles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.errors import InputError
from geometry.procrustes import align, apply

SPREAD_FLOOR_MM = 0.3  # smallest per-point unexplained spread: no point is trusted beyond a third of a mm


@dataclass
class FaceModel:
    """reference_mm (M, 3) centred; basis_mm (K, M, 3): the shape change per unit whitened coefficient;
    spread_mm (M,): per point, the RMS (per coordinate) deformation the basis does not explain;
    source: where it came from (for reports)."""

    reference_mm: np.ndarray
    basis_mm: np.ndarray
    spread_mm: np.ndarray
    source: str = ""
    identity_mm: np.ndarray | None = None  # (J, M, 3) a generic model's person-to-person shape components

    def personalised(self, identity_coeffs: np.ndarray) -> FaceModel:
        """This model with its identity components fixed at `identity_coeffs` (J,): one person's face, the
        remaining basis (expressions) still free per frame."""
        if self.identity_mm is None or not len(self.identity_mm):
            return self
        ref = self.reference_mm + np.tensordot(np.asarray(identity_coeffs, float), self.identity_mm, axes=(0, 0))
        return FaceModel(ref - ref.mean(0), self.basis_mm, self.spread_mm, f"{self.source}, personalised")

    def with_identity_free(self) -> FaceModel:
        """This model with identity and expression components together in one basis (identity first)."""
        if self.identity_mm is None or not len(self.identity_mm):
            return self
        return FaceModel(self.reference_mm, np.concatenate([self.identity_mm, self.basis_mm]), self.spread_mm,
                         self.source)

    @property
    def n_points(self) -> int:
        """Number of model points M."""
        return int(self.reference_mm.shape[0])

    @property
    def n_components(self) -> int:
        """Number of shape components K."""
        return int(self.basis_mm.shape[0])

    @property
    def basis_mkc(self) -> np.ndarray:
        """The basis laid out (M, K, 3) (contiguous), for batched Jacobians."""
        if getattr(self, "_mkc", None) is None or self._mkc.shape[1] != self.basis_mm.shape[0]:
            self._mkc = np.ascontiguousarray(np.moveaxis(self.basis_mm, 0, 1))
        return self._mkc

    def shape(self, coeffs: np.ndarray) -> np.ndarray:
        """Model shapes (..., M, 3) for whitened coefficients (..., K)."""
        c = np.asarray(coeffs, float)
        return self.reference_mm + np.tensordot(c, self.basis_mm, axes=([-1], [0]))

    def spread(self, with_shape: bool) -> np.ndarray:
        """Per-point unexplained spread (M,) mm: what the basis leaves when the shape is fitted, else the
        whole deformation (basis motion included)."""
        if with_shape or not self.n_components:
            return self.spread_mm
        return np.sqrt(self.spread_mm ** 2 + (self.basis_mm ** 2).sum((0, 2)) / 3.0)

    def stable_order(self) -> np.ndarray:
        """Point indices from the least to the most deforming (by unexplained spread plus basis motion)."""
        return np.argsort(self.spread(False), kind="stable")


def _check(reference: np.ndarray, shapes: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """reference (M, 3) and shapes (N, M, 3) as float, or an InputError naming what is wrong."""
    ref = np.asarray(reference, float)
    if ref.ndim != 2 or ref.shape[1] != 3 or ref.shape[0] < 4 or not np.isfinite(ref).all():
        raise InputError(f"model reference must be a complete M x 3 array (M >= 4) in mm, got shape {ref.shape}")
    if shapes is None:
        return ref, None
    s = np.asarray(shapes, float)
    if s.ndim != 3 or s.shape[1:] != ref.shape:
        raise InputError(f"model shapes must be N x {ref.shape[0]} x 3 like the reference, got {s.shape}")
    return ref, s


def align_shapes(reference_mm: np.ndarray, shapes_mm: np.ndarray, iterations: int = 6) -> np.ndarray:
    """Shapes (N, M, 3) brought rigidly onto the reference by iteratively reweighted Procrustes: each point
    weighs 1 / (its RMS motion about the reference^2 + floor^2), so deforming points barely steer the fit."""
    w = np.ones(reference_mm.shape[0])
    head = shapes_mm
    for _ in range(iterations):
        R, _, t = align(shapes_mm, reference_mm[None], weights=w)
        head = apply(R, 1.0, t, shapes_mm)
        with np.errstate(invalid="ignore"):
            r2 = np.nanmean(np.sum((head - reference_mm) ** 2, -1), axis=0)
        w = 1.0 / (np.nan_to_num(r2, nan=1e6) + SPREAD_FLOOR_MM ** 2)
    return head


def from_shapes(reference_mm: np.ndarray, shapes_mm: np.ndarray | None = None, n_components: int = 8,
                variance_kept: float = 0.97, generic_spread_mm: float | np.ndarray = 2.0,
                source: str = "", spread_floor_mm: float = SPREAD_FLOOR_MM) -> FaceModel:
    """A FaceModel from a reference and (optionally) the subject's shapes of other sessions (see module doc);
    spread_floor_mm: the least unexplained spread any point is given (a generic model, fitted to faces it
    has never seen, should say so with a larger one)."""
    ref, shapes = _check(reference_mm, shapes_mm)
    ref = ref - ref.mean(0)
    M = ref.shape[0]
    if shapes is None or len(shapes) < 3:
        spread = np.broadcast_to(np.asarray(generic_spread_mm, float), (M,)).copy()
        return FaceModel(ref, np.zeros((0, M, 3)), np.maximum(spread, spread_floor_mm), source or "reference")
    head = align_shapes(ref, shapes)
    d = (head - ref).reshape(len(head), -1)
    d = d[np.isfinite(d).all(1)]
    if len(d) < 3:
        raise InputError("model shapes: fewer than 3 complete shapes to learn a shape model from")
    mean = d.mean(0)
    basis, resid = _pca_basis(d - mean, n_components, variance_kept)
    basis = basis.reshape(-1, M, 3)
    x = resid
    spread = np.sqrt((resid.reshape(len(x), M, 3) ** 2).mean((0, 2)))
    # the model's reference is the shapes' mean (the neutral reference moved by the mean deformation), so
    # coefficients near 0 are typical, and the prior on them is the unit normal the whitening gives
    centre = (ref + mean.reshape(M, 3))
    return FaceModel(centre - centre.mean(0), basis, np.maximum(spread, spread_floor_mm),
                     source or f"reference + {len(d)} shapes")


def _pca_basis(x: np.ndarray, n_components: int, variance_kept: float) -> tuple[np.ndarray, np.ndarray]:
    """(whitened basis (K, D): each component times its std, residual (N, D)) of centred rows x (N, D): the
    leading components keeping `variance_kept` of the variance, at most n_components (eigenvectors of the
    D x D scatter: cheaper than an SVD of the rows, and far cheaper under a loaded multi-threaded BLAS)."""
    ev, vec = np.linalg.eigh(x.T @ x / max(len(x) - 1, 1))
    ev, vec = np.maximum(ev[::-1], 0.0), vec[:, ::-1]
    share = np.cumsum(ev) / max(ev.sum(), 1e-300)
    k = int(min(n_components, np.searchsorted(share, variance_kept) + 1, len(ev), max(len(x) - 1, 1)))
    v = vec[:, :k].T
    return v * np.sqrt(ev[:k])[:, None], x - (x @ v.T) @ v


def from_people(neutral_mm: np.ndarray, expression_mm: np.ndarray, n_identity: int = 6, n_expression: int = 6,
                source: str = "", spread_floor_mm: float = SPREAD_FLOOR_MM) -> FaceModel:
    """A generic model with identity kept apart from expression: `neutral_mm` (P, M, 3) people's neutral
    faces (head frame), `expression_mm` (N, M, 3) expression displacements from a person's neutral. The
    monocular fit holds the identity constant over a sequence and lets only the expression vary per frame."""
    ref0 = neutral_mm.mean(0)
    people = align_shapes(ref0 - ref0.mean(0), neutral_mm)
    ref = people.mean(0)
    M = ref.shape[0]
    ident, r_id = _pca_basis((people - ref).reshape(len(people), -1), n_identity, 0.99)
    expr, r_ex = _pca_basis(expression_mm.reshape(len(expression_mm), -1) - expression_mm.reshape(
        len(expression_mm), -1).mean(0), n_expression, 0.99)
    spread = np.sqrt((r_ex.reshape(-1, M, 3) ** 2).mean((0, 2)) + (r_id.reshape(-1, M, 3) ** 2).mean((0, 2)))
    centre = ref + expression_mm.mean(0)
    return FaceModel(centre - centre.mean(0), expr.reshape(-1, M, 3), np.maximum(spread, spread_floor_mm),
                     source or f"{len(people)} people, {len(expression_mm)} expressions", ident.reshape(-1, M, 3))


def load(path: str) -> FaceModel:
    """A model .npz (`reference`, optional `shapes`), InputError naming the file when it is not one."""
    from geometry.npz import first_key, read_npz

    z = read_npz(path, "a model .npz")
    first_key(z, ("reference",), path, "save the model with np.savez(path, reference=M x 3 mm, shapes=N x M x 3)")
    ref = np.asarray(z["reference"], float)
    shapes = np.asarray(z["shapes"], float) if "shapes" in z else None
    try:
        return from_shapes(ref, shapes, source=str(path))
    except InputError as e:
        raise InputError(str(e), path=path) from None
