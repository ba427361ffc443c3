"""The one distortion model: camera.undistort inverts camera.distort and agrees with OpenCV's iterative inverse."""

from __future__ import annotations

import cv2
import numpy as np

from geometry.camera import Camera, distort, undistort

DIST = np.array([-0.28, 0.11, 0.0012, -0.0008, -0.02])  # a wide lens: strong barrel distortion, some tangential


def _ideal(n: int, seed: int = 3) -> np.ndarray:
    """Ideal normalised points over a 16:9 frame of ~70 deg horizontal field of view."""
    return np.random.default_rng(seed).uniform([-0.7, -0.4], [0.7, 0.4], (n, 2))


def test_undistort_inverts_distort_and_keeps_nan():
    xy = _ideal(2000)
    xy[5] = np.nan
    back = undistort(distort(xy, DIST), DIST)
    ok = np.isfinite(xy).all(-1)
    assert np.abs(back[ok] - xy[ok]).max() < 1e-12
    assert np.isnan(back[5]).all()


def test_undistort_points_match_opencv_iterative_inverse():
    K = np.array([[900.0, 0, 640], [0, 905.0, 360], [0, 0, 1]])
    cam = Camera("c", K, DIST, np.eye(3), np.zeros(3), 1280, 720)
    uv = cam.normalised_to_pixels(distort(_ideal(500, 7), DIST))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, DIST, criteria=crit).reshape(-1, 2)
    assert np.abs(cam.undistort_points(uv) - ref).max() < 1e-9
