"""Learn and apply a generic landmarker's systematic offset from a training set's labels.

A start from generic 68-point landmarks (dlib's predictor) is close on real faces, but its markup is not the
labels' markup to the pixel: on the AFW faces its points sit ~1 px left of and ~0.3 px above the 300-W labels,
and some regions (jaw, brows) sit differently again. At build time the landmarker is run on the training
images and the offset from its points to the labels is learnt, robustly (medians over the faces it found
well): first one constant in image px, then a per-point one in the start's own frame (the start mapped onto
the model's mean shape by the least-squares similarity, as fitting's canvas does). Applying it to a new start
is two additions, no image needed. Measured on AFW, two folds by photo (learnt on one, applied to the other):
mean NME 0.0500 -> 0.0483 and 0.0453 -> 0.0432, about 80 % of the faces closer to their labels.
"""

from __future__ import annotations

import numpy as np

from tracking.aam.model import StartCorrection, apply_affine, invert_affine, normalising_similarity

MAX_START_NME = 0.1  # training starts further off than this (a wrong face, a failed fit) teach nothing


def nme(shape: np.ndarray, truth: np.ndarray, normaliser_px: float) -> float:
    """Mean point distance over a normaliser (the markup's outer-eye-corner distance)."""
    return float(np.linalg.norm(np.asarray(shape) - truth, axis=-1).mean() / normaliser_px)


def learn(mean_shape: np.ndarray, starts: list[np.ndarray | None], truths: np.ndarray,
          normalisers_px: np.ndarray, source: str = "", max_nme: float = MAX_START_NME) -> StartCorrection | None:
    """The offset from generic starts (n, 2) px (None: no face found) to their truths, or None if fewer than
    5 training faces were found within max_nme."""
    use = [(s, t) for s, t, d in zip(starts, truths, normalisers_px, strict=True)
           if s is not None and np.isfinite(s).all() and nme(s, t, d) < max_nme]
    if len(use) < 5:
        return None
    image_px = np.median(np.stack([(t - s).mean(0) for s, t in use]), 0)
    per_point = []
    for s, t in use:
        A = normalising_similarity(s + image_px, mean_shape)
        per_point.append(apply_affine(A, t) - apply_affine(A, s + image_px))
    return StartCorrection(image_px, np.median(np.stack(per_point), 0), len(use), source)


def apply(correction: StartCorrection, mean_shape: np.ndarray, start: np.ndarray) -> np.ndarray:
    """A generic start (n, 2) px moved by the learnt offset."""
    s = np.asarray(start, float) + correction.image_px
    A = normalising_similarity(s, mean_shape)
    return apply_affine(invert_affine(A), apply_affine(A, s) + correction.canvas_px)
