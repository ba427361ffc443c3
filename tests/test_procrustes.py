"""Procrustes: batched ordinary alignment against known similarities and scipy; GPA recovers a template."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geometry.procrustes import align, align_points, apply, generalised, invert


def _random_rotations(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """n random proper rotations in d dimensions (QR of Gaussian matrices, det fixed to +1)."""
    q, r = np.linalg.qr(rng.normal(size=(n, d, d)))
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[:, None, :]
    det = np.linalg.det(q)
    q[det < 0, :, 0] *= -1
    return q


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("scale", [False, True])
def test_recovers_known_similarity(d: int, scale: bool) -> None:
    rng = np.random.default_rng(d + 10 * scale)
    n, m = 50, 12
    src = rng.normal(size=(n, m, d)) * 30
    R = _random_rotations(n, d, rng)
    s = rng.uniform(0.5, 2.0, n) if scale else np.ones(n)
    t = rng.normal(size=(n, d)) * 100
    dst = apply(R, s, t, src)
    R2, s2, t2 = align(src, dst, scale=scale)
    np.testing.assert_allclose(R2, R, atol=1e-9)
    np.testing.assert_allclose(s2, s, atol=1e-9)
    np.testing.assert_allclose(t2, t, atol=1e-7)
    np.testing.assert_allclose(np.linalg.det(R2), 1.0, atol=1e-12)


def test_matches_scipy_align_vectors_with_noise() -> None:
    rng = np.random.default_rng(1)
    src = rng.normal(size=(20, 3)) * 10
    src -= src.mean(0)
    R = Rotation.random(random_state=3).as_matrix()
    dst = src @ R.T + rng.normal(size=src.shape) * 0.5
    dst -= dst.mean(0)
    R2, s2, _ = align(src, dst)
    ref, _ = Rotation.align_vectors(dst, src)
    np.testing.assert_allclose(R2, ref.as_matrix(), atol=1e-9)
    assert s2 == 1.0


def test_reflection_is_never_returned() -> None:
    rng = np.random.default_rng(2)
    src = rng.normal(size=(10, 3))
    dst = src * np.array([-1.0, 1.0, 1.0])  # a mirror image: best orthogonal map is a reflection
    R, _, _ = align(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_weights_and_nan_points_drop_out() -> None:
    rng = np.random.default_rng(4)
    src = rng.normal(size=(15, 3)) * 20
    R = Rotation.random(random_state=5).as_matrix()
    dst = src @ R.T + 7.0
    dst[:5] += rng.normal(size=(5, 3)) * 50  # corrupt five points
    w = np.r_[np.zeros(5), np.ones(10)]
    R1, _, t1 = align(src, dst, weights=w)
    np.testing.assert_allclose(R1, R, atol=1e-9)
    dst_nan = dst.copy()
    dst_nan[:5] = np.nan
    R2, _, t2 = align(src, dst_nan)
    np.testing.assert_allclose(R2, R1, atol=1e-12)
    np.testing.assert_allclose(t2, t1, atol=1e-9)


def test_too_few_points_gives_nan() -> None:
    src = np.random.default_rng(0).normal(size=(4, 3))
    dst = src.copy()
    dst[1:] = np.nan
    R, s, t = align(src, dst)
    assert np.isnan(R).all() and np.isnan(t).all()


def test_invert_round_trip() -> None:
    rng = np.random.default_rng(6)
    R = _random_rotations(3, 3, rng)
    s, t = np.array([1.0, 2.0, 0.5]), rng.normal(size=(3, 3))
    pts = rng.normal(size=(3, 8, 3))
    back = apply(*invert(R, s, t), apply(R, s, t, pts))
    np.testing.assert_allclose(back, pts, atol=1e-12)


@pytest.mark.parametrize("d", [2, 3])
def test_generalised_recovers_template(d: int) -> None:
    rng = np.random.default_rng(7)
    template = rng.normal(size=(20, d)) * 10
    n = 30
    R = _random_rotations(n, d, rng)
    s = rng.uniform(0.5, 2, n)
    t = rng.normal(size=(n, d)) * 50
    shapes = apply(R, s, t, template[None] + rng.normal(size=(n, 20, d)) * 0.01)
    aligned, mean = generalised(shapes, scale=True)
    # all aligned shapes agree with each other and with the mean to the noise level
    assert np.abs(aligned - mean).max() < 0.1
    # the mean is the template up to a similarity
    fitted = align_points(template, mean, scale=True)
    assert np.sqrt(np.mean((fitted - mean) ** 2)) < 0.02 * np.std(mean)
    # gauge pinned to the first shape, centred at the origin
    np.testing.assert_allclose(mean.mean(0), 0, atol=1e-9)
    first = shapes[0] - shapes[0].mean(0)
    assert np.linalg.norm(mean) == pytest.approx(np.linalg.norm(first), rel=0.01)


def test_three_points_rank_deficient_covariance_uses_svd_path() -> None:
    rng = np.random.default_rng(8)
    src = rng.normal(size=(40, 3, 3)) * 20  # 3 points: the cross-covariance has rank 2
    R = _random_rotations(40, 3, rng)
    dst = apply(R, np.ones(40), rng.normal(size=(40, 3)), src)
    R2, _, _ = align(src, dst)
    np.testing.assert_allclose(R2, R, atol=1e-9)
