"""Dense image features an AAM can model: raw grey levels or image gradient orientations (IGO).

Every feature function maps a grey float32 image (h, w) to a float32 (h, w, C) array. IGO (cos and sin of the
gradient angle) is insensitive to lighting and contrast, which helps across people and sessions.
"""

from __future__ import annotations

import cv2
import numpy as np

from geometry.errors import InputError


def grey(img: np.ndarray) -> np.ndarray:
    """Grey levels (h, w, 1), 0-255 float32."""
    return img[..., None]


def igo(img: np.ndarray) -> np.ndarray:
    """Gradient orientation features (h, w, 2): cos and sin of the angle, zero where the image is flat."""
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt(gx * gx + gy * gy) + 1e-3
    return np.stack([gx / mag, gy / mag], axis=-1)


FEATURES = {"grey": (grey, 1), "igo": (igo, 2)}


def feature_fn(name: str):
    """The feature function and its channel count for a feature name."""
    if name not in FEATURES:
        raise InputError(f"unknown AAM feature {name!r}", hint=f"choose one of {sorted(FEATURES)}")
    return FEATURES[name]


def to_grey(image: np.ndarray, path: str | None = None) -> np.ndarray:
    """Grey uint8/float image from grey, BGR or BGRA input (clear error for anything else)."""
    img = np.asarray(image)
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[..., 0]
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    raise InputError(f"not an image (array of shape {img.shape})", path=path,
                     hint="give a grey or BGR image")
