"""Frames most worth adding to a stream's training set: those least like what the model was built from.

Shapes are similarity-aligned to the training mean (so only pose/expression counts, not position or
size) and chosen greedily by farthest-point sampling from the current training shapes, as the thesis
chose extreme poses by hand; failed frames get a bonus, since the model does not cover them.
"""

from __future__ import annotations

import numpy as np

from capture.store import STATUS
from geometry import procrustes


def normalise(shapes: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Similarity-align shapes (N, P, 2) to `reference` (P, 2) and scale to unit RMS radius."""
    ref = reference - reference.mean(0)
    ref = ref / np.sqrt((ref ** 2).sum(-1).mean())
    R, s, t = procrustes.align(shapes, np.broadcast_to(ref, shapes.shape), scale=True)
    return procrustes.apply(R, s, t, shapes)


def suggest_frames(landmarks: np.ndarray, training: np.ndarray, status: np.ndarray | None = None,
                   k: int = 10, exclude: np.ndarray | None = None) -> list[tuple[int, float]]:
    """Up to k (frame, distance) pairs, most novel first, from a stream's landmarks (F, P, 2)."""
    valid = np.isfinite(landmarks).all(axis=(1, 2))
    if exclude is not None:
        valid &= ~np.asarray(exclude, bool)
    frames = np.flatnonzero(valid)
    if frames.size == 0:
        return []
    ref = np.nanmean(training, axis=0) if len(training) else landmarks[frames[0]]
    cand = normalise(landmarks[frames].astype(float), ref).reshape(len(frames), -1)
    chosen = normalise(np.asarray(training, float), ref).reshape(len(training), -1) if len(training) else \
        np.zeros((0, cand.shape[1]))
    bonus = np.zeros(len(frames))
    if status is not None:
        bonus[np.asarray(status)[frames] == STATUS["failed"]] = 0.05
    if len(chosen) == 0:  # nothing annotated yet: start from the most extreme shape (farthest from the mean)
        dist = np.linalg.norm(cand - cand.mean(0), axis=-1)
    else:
        dist = np.min(np.linalg.norm(cand[:, None] - chosen[None], axis=-1), axis=1)
    out = []
    for _ in range(min(k, len(frames))):
        score = dist + bonus
        i = int(np.argmax(score))
        if len(out) and dist[i] <= 1e-9:
            break
        out.append((int(frames[i]), float(dist[i])))
        dist = np.minimum(dist, np.linalg.norm(cand - cand[i], axis=-1))
        dist[i] = 0.0
    return out


def appearance_frames(features: np.ndarray, k: int, seed: int = 0, dims: int = 16) -> list[int]:
    """Indices of k rows of `features` (N, D) spread over their appearance: k-means (OpenCV) on the leading
    principal components, the member nearest each centre (as SLEAP's image-feature suggestions do)."""
    import cv2

    x = np.asarray(features, np.float32)
    if len(x) <= k:
        return list(range(len(x)))
    x = x - x.mean(0)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    z = np.ascontiguousarray(x @ vt[:dims].T, np.float32)
    cv2.setRNGSeed(seed)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    _, labels, centres = cv2.kmeans(z, k, None, crit, 4, cv2.KMEANS_PP_CENTERS)
    chosen = []
    for c in range(k):
        members = np.flatnonzero(labels.ravel() == c)
        if members.size:
            chosen.append(int(members[np.argmin(np.linalg.norm(z[members] - centres[c], axis=1))]))
    return sorted(set(chosen))
