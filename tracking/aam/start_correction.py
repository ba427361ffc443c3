"""Learn and apply a generic landmarker's systematic offset from a training set's labels.

A start from generic 68-point landmarks (dlib's predictor) is close on real faces, but its markup is not the
labels' markup to the pixel: on the AFW faces its points sit about 1 % of the eye distance left of and a
little above the 300-W labels, and some regions (jaw, brows) sit differently again. The offset grows with the
face (AFW scaled by 0.7, 1 and 1.6: 0.8, 1.1 and 1.75 px in x), so it is learnt in the start's own frame:
the start mapped onto the model's mean shape by the least-squares similarity, as fitting's canvas does. At
build time the landmarker is run on the training images, and the per-point offset from its points to the
labels is the median over the faces it found well. Applying it to a new start needs no image.
Measured on AFW, two folds by photo (learnt on one, applied to the other): mean NME 0.0500 -> 0.0482 and
0.0453 -> 0.0432, about 80 % of the faces closer to their labels.
"""

from __future__ import annotations

import numpy as np

from tracking.aam.model import StartCorrection, apply_affine, invert_affine, normalising_similarity

MAX_START_NME = 0.1  # training starts further off than this (a wrong face, a failed fit) teach nothing
MIN_FACES = 20  # fewer usable training faces learn no correction (AFW: from 5, noise outweighs the offset)


def nme(shape: np.ndarray, truth: np.ndarray, normaliser_px: float) -> float:
    """Mean point distance over a normaliser (the markup's outer-eye-corner distance)."""
    return float(np.linalg.norm(np.asarray(shape) - truth, axis=-1).mean() / normaliser_px)


def learn(mean_shape: np.ndarray, starts: list[np.ndarray | None], truths: np.ndarray,
          normalisers_px: np.ndarray, source: str = "", max_nme: float = MAX_START_NME) -> StartCorrection | None:
    """The offset from generic starts (n, 2) px (None: no face found) to their truths, or None if fewer than
    MIN_FACES training faces were found within max_nme."""
    offsets = []
    for s, t, d in zip(starts, truths, normalisers_px, strict=True):
        if s is None or not np.isfinite(s).all() or not nme(s, t, d) < max_nme:
            continue
        A = normalising_similarity(s, mean_shape)
        offsets.append(apply_affine(A, t) - apply_affine(A, s))
    if len(offsets) < MIN_FACES:
        return None
    return StartCorrection(np.median(np.stack(offsets), 0), len(offsets), source)


def apply(correction: StartCorrection, mean_shape: np.ndarray, start: np.ndarray) -> np.ndarray:
    """A generic start (n, 2) px moved by the learnt offset."""
    s = np.asarray(start, float)
    A = normalising_similarity(s, mean_shape)
    return apply_affine(invert_affine(A), apply_affine(A, s) + correction.canvas_px)
