"""Synthetic AAM fixtures (helpers, no tests) for test_aam*.py and test_track*.py: faces rendered with OpenCV.

Images are rendered triangle by triangle with OpenCV's affine warps (an implementation independent of
geometry.warp), from a smooth random texture, so the ground-truth landmarks of every image are known.
"""

from __future__ import annotations

import cv2
import numpy as np


def template68(width: float = 100.0) -> np.ndarray:
    """A frontal 68-point face (iBUG order), (x, y) px, centred at the origin, about `width` wide."""
    phi = np.pi * np.arange(17) / 16
    jaw = np.stack([-70 * np.cos(phi), -30 + 100 * np.sin(phi)], -1)
    brow = np.stack([np.linspace(-58, -16, 5), -50 - 7 * np.sin(np.linspace(0.3, 2.8, 5))], -1)
    bridge = np.stack([np.zeros(4), [-38, -26, -13, 0]], -1)
    nose = np.array([[-14, 8], [-7, 10.5], [0, 11.5], [7, 10.5], [14, 8]], float)
    eye = np.array([[-45, -35], [-37, -39.5], [-27, -39.5], [-19, -34], [-27, -31], [-37, -31]], float)
    outer = np.array([[-25, 32], [-15, 27], [-6, 24], [0, 25], [6, 24], [15, 27], [25, 32],
                      [15, 39], [6, 42], [0, 43], [-6, 42], [-15, 39]], float)
    inner = np.array([[-21, 32], [-7, 30], [0, 30], [7, 30], [21, 32], [7, 34], [0, 34], [-7, 34]], float)
    pts = np.concatenate([jaw, brow, brow[::-1] * [-1, 1], bridge, nose, eye,
                          eye[[3, 2, 1, 0, 5, 4]] * [-1, 1], outer, inner])
    return pts * (width / 140.0)


def deformation_modes(n: int = 68) -> np.ndarray:
    """Two smooth non-rigid modes (2, n, 2) px per unit: jaw open and brow raise (about 1 px a unit)."""
    t = template68()
    jaw = np.zeros((n, 2))
    jaw[:, 1] = np.clip((t[:, 1] - 20) / 50, 0, None)  # lower face moves down
    jaw[60:68] *= [1, 0.5]
    brow = np.zeros((n, 2))
    brow[17:27, 1] = -1.0
    return np.stack([jaw * 4, brow * 3])


def texture(size: int = 400, seed: int = 0) -> np.ndarray:
    """A smooth random grey texture (uint8) with blobs and edges, so gradients exist everywhere."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(0, 1, (size, size)).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), 6) * 900 + cv2.GaussianBlur(noise, (0, 0), 2) * 90
    return np.clip(img + 128, 0, 255).astype(np.uint8)


def render(tex: np.ndarray, base: np.ndarray, shape: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Image (h, w) uint8 showing the texture region under `base` (texture px) deformed onto `shape`.

    Triangle by triangle with OpenCV (getAffineTransform + warpAffine + fillConvexPoly on a 16x
    sub-pixel grid), independent of geometry.warp; the background is the texture under the best similarity.
    """
    from scipy.spatial import Delaunay

    h, w = out_hw
    A, _ = cv2.estimateAffinePartial2D(shape.astype(np.float32), base.astype(np.float32))
    img = cv2.warpAffine(tex, A, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    for tri in Delaunay(base).simplices:
        src, dst = base[tri].astype(np.float32), shape[tri].astype(np.float32)
        M = cv2.getAffineTransform(dst, src)  # output pixel -> texture pixel
        warped = cv2.warpAffine(tex, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        mask = np.zeros((h, w), np.uint8)
        cv2.fillConvexPoly(mask, np.round(dst * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
        img[mask > 0] = warped[mask > 0]
    return img


def sequence_shapes(n: int, rng: np.random.Generator, centre=(160.0, 140.0), width: float = 100.0,
                    spread: float = 1.0) -> np.ndarray:
    """Random face shapes (n, 68, 2): rotation, scale, translation and non-rigid coefficients."""
    t = template68(width)
    modes = deformation_modes()
    out = []
    for _ in range(n):
        c = rng.uniform(-2, 2, 2) * spread
        s = t + np.tensordot(c, modes, 1)
        ang = rng.uniform(-0.15, 0.15) * spread
        sc = 1 + rng.uniform(-0.08, 0.08) * spread
        R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        out.append(s @ R.T * sc + np.asarray(centre) + rng.uniform(-8, 8, 2) * spread)
    return np.stack(out)


def dataset(n: int, seed: int = 0, hw=(280, 320)) -> tuple[list[np.ndarray], np.ndarray]:
    """n rendered images and their landmarks, from one texture."""
    rng = np.random.default_rng(seed)
    tex = texture(seed=1)
    base = template68(200) + 200
    shapes = sequence_shapes(n, rng)
    return [render(tex, base, s, hw) for s in shapes], shapes
