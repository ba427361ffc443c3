"""Build an AAM from annotated images: GPA, shape PCA, piecewise-affine appearance sampling, appearance PCA.

Shapes are aligned by generalised Procrustes (geometry.procrustes), the mean is scaled to `ref_width_px`
and centred in a canvas with a margin; the non-rigid modes are the PCA of the aligned shapes after the
similarity subspace is projected out. Each image is resampled into the canvas (the same path fitting uses),
warped onto the mean shape over the whole canvas (extrapolated outside the mesh, so the template gradient is
defined at its border), and the appearance PCA is taken over the mesh pixels, per pyramid level.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from geometry import procrustes
from geometry.errors import InputError
from geometry.shape_pca import principal_axes
from geometry.warp import PiecewiseAffineWarp, delaunay
from tracking.aam import cascade
from tracking.aam.model import AAM, LevelAppearance, apply_affine, canvas, shape_basis
from tracking.markup import IBUG68, Markup, scheme_for


def check_training_set(images: Sequence[np.ndarray], shapes: np.ndarray, markup: Markup,
                       names: Sequence[str] | None = None) -> np.ndarray:
    """Validate images and landmarks (N, n, 2): counts, NaN / inf, degenerate shapes -> InputError."""
    names = list(names) if names is not None else [f"training item {i}" for i in range(len(images))]
    if len(images) != len(shapes):
        raise InputError(f"{len(images)} images but {len(shapes)} landmark sets",
                         hint="give one landmark file per image")
    if len(images) < 2:
        raise InputError(f"an AAM needs at least 2 annotated images, got {len(images)}",
                         hint="annotate more frames (extreme poses are the most useful)")
    out = []
    for name, img, s in zip(names, images, shapes, strict=True):
        s = markup.check(np.asarray(s, float), path=name)
        if not np.all(np.isfinite(s)):
            bad = np.flatnonzero(~np.isfinite(s).all(-1))
            raise InputError(f"landmarks {bad[:8].tolist()} are NaN or infinite", path=name,
                             hint="complete the annotation of this frame or leave it out of the training set")
        if np.ptp(s, axis=0).min() < 4:
            raise InputError("landmarks are degenerate (all on one spot or line)", path=name)
        img = np.asarray(img)
        if img.ndim not in (2, 3) or min(img.shape[:2]) < 8:
            raise InputError(f"not an image (array of shape {img.shape})", path=name)
        out.append(s)
    return np.stack(out)


def build(images: Sequence[np.ndarray], shapes: np.ndarray, *, markup: Markup | None = None,
          names: Sequence[str] | None = None, levels: int = 2, ref_width_px: float = 70.0,
          margin: float = 0.25, shape_variance: float = 0.98, max_shape_modes: int = 20,
          appearance_variance: float = 0.98, max_appearance_modes: int = 60, features: str = "grey",
          triangles: np.ndarray | None = None, provenance: dict | None = None,
          cascade_stages: tuple[int, ...] | None = None, cascade_starts: int = 4, cascade_ridge: float = 3.0,
          seed: int = 0) -> AAM:
    """An AAM from images (grey or BGR) and their landmarks (N, n, 2) (x, y) px.

    cascade_stages[lv]: learnt fitting steps at level lv (finest first; tracking.aam.cascade), each trained
    from `cascade_starts` perturbed starts per image; zeros build a plain project-out model. By default 3 a
    level (even a handful of one person's frames: the tracker's re-initialisations from far off recover
    with the learnt steps where guarded project-out ones stall, tests/test_track_sequence.py).
    """
    if cascade_stages is None:
        cascade_stages = (3,) * levels
    shapes = np.asarray(shapes, float)
    markup = markup or scheme_for(shapes.shape[1] if shapes.ndim == 3 else 0)
    shapes = check_training_set(images, shapes, markup, names)
    aligned, mean = procrustes.generalised(shapes, scale=True)
    mean = mean - mean.mean(0)
    f = ref_width_px / np.ptp(mean[:, 0])
    mean *= f
    aligned = (aligned - aligned.mean(1, keepdims=True)) * f
    step = 2 ** (levels - 1)
    w = int(np.ceil(np.ptp(mean[:, 0]) * (1 + 2 * margin) / step) * step)
    h = int(np.ceil(np.ptp(mean[:, 1]) * (1 + 2 * margin) / step) * step)
    mean = mean - (mean.min(0) + mean.max(0)) / 2 + np.array([(w - 1) / 2, (h - 1) / 2])
    aligned = aligned + (mean.mean(0) - aligned.mean(1, keepdims=True))
    tri = delaunay(mean) if triangles is None else np.asarray(triangles, np.int64)
    modes, var = shape_pca(aligned, mean, shape_variance, max_shape_modes)
    model = AAM(markup=markup, triangles=tri, mean_shape=mean, shape_modes=modes, shape_var=var,
                canvas_hw=(h, w), levels=[], features=features, ref_width_px=ref_width_px,
                provenance=provenance or {}, parameters={
                    "levels": levels, "margin": margin, "shape_variance": shape_variance,
                    "max_shape_modes": max_shape_modes, "appearance_variance": appearance_variance,
                    "max_appearance_modes": max_appearance_modes, "features": features,
                    "cascade_stages": list(cascade_stages), "cascade_starts": cascade_starts,
                    "cascade_images": len(images)})
    model.levels = [None] * levels  # canvas() only needs the level count
    canv = [canvas(model, img, s) for img, s in zip(images, shapes, strict=True)]
    model.levels = appearance_levels(model, canv, shapes, appearance_variance, max_appearance_modes)
    if any(cascade_stages):
        model.cascade = cascade.train(model, canv, shapes, tuple(cascade_stages), cascade_starts,
                                      ridge=cascade_ridge, seed=seed)
        model.invalidate()
    return model


def shape_pca(aligned: np.ndarray, mean: np.ndarray, keep: float, max_modes: int) -> tuple[np.ndarray, np.ndarray]:
    """Non-rigid shape modes (k, n, 2) and variances (k,) of aligned shapes, similarity subspace removed."""
    n = len(mean)
    sim = shape_basis(mean, np.zeros((0, n, 2)))
    d = (aligned - mean).reshape(len(aligned), -1)
    d = d - (d @ sim) @ sim.T
    if len(aligned) < 2:
        return np.zeros((0, n, 2)), np.zeros(0)
    vt, var = principal_axes(d)
    k = _keep(var, keep, max_modes)
    return vt[:k].reshape(k, n, 2), var[:k]


def _keep(var: np.ndarray, keep: float, max_modes: int) -> int:
    """Number of leading components explaining `keep` of the variance (at most max_modes)."""
    if var.sum() <= 0:
        return 0
    frac = np.cumsum(var) / var.sum()
    k = int(np.searchsorted(frac, keep - 1e-12) + 1) if keep < 1 else int((var > 1e-10 * var[0]).sum())
    return max(0, min(k, max_modes, int((var > 1e-10 * var[0]).sum())))


def appearance_levels(model: AAM, canv: list, shapes: np.ndarray, keep: float,
                      max_modes: int) -> list[LevelAppearance]:
    """Per-level appearance from the training canvases [(level features, A)]: mean image and PCA modes."""
    n_levels = int(model.parameters["levels"])
    out = []
    for lv in range(n_levels):
        s0 = model.level_shape(lv)
        hw = model.level_hw(lv)
        full = PiecewiseAffineWarp(s0, model.triangles, hw, pixels="all")
        samples = []
        for (feats, A), s in zip(canv, shapes, strict=True):
            samples.append(full.sample(feats[lv], apply_affine(A, s) / 2.0 ** lv).copy())
        X = np.stack(samples).reshape(len(samples), hw[0] * hw[1], -1)  # (N, h*w, C)
        mean_img = X.mean(0).reshape(hw[0], hw[1], -1).astype(np.float32)
        inside = full.mask.ravel()
        Xi = X[:, inside].reshape(len(samples), -1).astype(np.float64)
        d = Xi - Xi.mean(0)
        _, s, vt = np.linalg.svd(d, full_matrices=False)
        var = s ** 2 / max(len(samples) - 1, 1)
        k = _keep(var, keep, max_modes)
        out.append(LevelAppearance(mean_img, vt[:k].astype(np.float32), var[:k]))
    return out


IBUG68_MIRROR = IBUG68.mirror_permutation()  # the mirror pairs are markup data (tracking.markup)


def mirrored(images: Sequence[np.ndarray], shapes: np.ndarray,
             perm: np.ndarray = IBUG68_MIRROR) -> tuple[list[np.ndarray], np.ndarray]:
    """Left-right mirrored copies of images and their landmarks (x -> w - 1 - x, points renumbered by perm)."""
    out_img, out_s = [], []
    for img, s in zip(images, np.asarray(shapes, float), strict=True):
        out_img.append(np.ascontiguousarray(img[:, ::-1]))
        m = s[perm].copy()
        m[:, 0] = img.shape[1] - 1 - m[:, 0]
        out_s.append(m)
    return out_img, np.stack(out_s)
