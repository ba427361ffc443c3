"""geometry.rotations (on scipy's Rotation) against hand-written Eq. 3.19-3.21, OpenCV and an SVD mean."""

from __future__ import annotations

import cv2
import numpy as np

from geometry.rotations import (
    angle_between_deg,
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_rodrigues,
    mean_rotation,
    rodrigues_to_matrix,
)


def _eq_3_19(angles_deg: np.ndarray) -> np.ndarray:
    """Z(roll) @ Y(yaw) @ X(nod) written out element by element (one set of angles)."""
    p, t, f = np.deg2rad(angles_deg)
    X = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Y = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    Z = np.array([[np.cos(f), -np.sin(f), 0], [np.sin(f), np.cos(f), 0], [0, 0, 1]])
    return Z @ Y @ X


def test_euler_convention_is_eq_3_21() -> None:
    rng = np.random.default_rng(0)
    ang = rng.uniform(-80, 80, (200, 3))
    R = euler_to_matrix(ang)
    np.testing.assert_allclose(R, np.stack([_eq_3_19(a) for a in ang]), atol=1e-14)
    back = np.rad2deg(np.stack([np.arctan2(R[:, 2, 1], R[:, 2, 2]), -np.arcsin(R[:, 2, 0]),
                                np.arctan2(R[:, 1, 0], R[:, 0, 0])], -1))  # Eq. 3.21 by hand
    np.testing.assert_allclose(matrix_to_euler(R), back, atol=1e-9)
    np.testing.assert_allclose(matrix_to_euler(R), ang, atol=1e-9)
    # batched over any leading axes; frames without a pose stay NaN
    R4 = R.reshape(4, 50, 3, 3).copy()
    R4[1, 7] = np.nan
    e = matrix_to_euler(R4)
    assert e.shape == (4, 50, 3) and np.isnan(e[1, 7]).all() and np.isfinite(e).sum() == 199 * 3
    assert np.isnan(matrix_to_euler(np.full((3, 3), np.nan))).all()


def test_axis_angle_and_geodesic_angle_match_opencv() -> None:
    rng = np.random.default_rng(1)
    rv = rng.normal(size=(50, 3))
    R = rodrigues_to_matrix(rv)
    np.testing.assert_allclose(R, np.stack([cv2.Rodrigues(v)[0] for v in rv]), atol=1e-12)
    np.testing.assert_allclose(matrix_to_rodrigues(R),
                               np.stack([cv2.Rodrigues(m)[0].ravel() for m in R]), atol=1e-9)
    ang = angle_between_deg(R[:-1], R[1:])
    rel = np.swapaxes(R[:-1], -1, -2) @ R[1:]
    by_trace = np.rad2deg(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    np.testing.assert_allclose(ang, by_trace, atol=1e-6)
    assert float(angle_between_deg(R[0], R[0])) < 1e-6


def test_mean_rotation_is_the_projected_arithmetic_mean() -> None:
    rng = np.random.default_rng(2)
    R = euler_to_matrix(rng.normal(size=(300, 3)) * 8 + [5, -10, 3])
    R[::17] = np.nan
    m = np.nanmean(R, axis=0)
    U, _, Vt = np.linalg.svd(m)
    ref = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    np.testing.assert_allclose(mean_rotation(R), ref, atol=1e-12)
    assert np.isnan(mean_rotation(np.full((4, 3, 3), np.nan))).all()
