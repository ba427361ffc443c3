"""Euler angles (nod ψ about x, yaw θ about y, roll φ about z, degrees) <-> rotation matrices.

Convention (thesis Eq. 3.19-3.21). The thesis writes R = X·Y·Z but extracts the angles with
ψ = atan2(r32, r33), θ = -asin(r31), φ = atan2(r21, r11), which is the exact inverse of the
column-vector product R = Z·Y·X (x applied first, then y, then z). We adopt that product so that
Eq. 3.21 is exact: angles -> matrix -> angles round-trips to machine precision for |θ| < 90°.
All functions are batched over leading axes.
"""

from __future__ import annotations

import numpy as np


def axis_matrices(angles_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three elementary rotations X(ψ), Y(θ), Z(φ) (Eq. 3.19) for angles (..., 3) in degrees."""
    a = np.deg2rad(np.asarray(angles_deg, dtype=float))
    c, s = np.cos(a), np.sin(a)
    shape = a.shape[:-1] + (3, 3)
    X, Y, Z = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    X[..., 0, 0] = 1
    X[..., 1, 1], X[..., 1, 2], X[..., 2, 1], X[..., 2, 2] = c[..., 0], -s[..., 0], s[..., 0], c[..., 0]
    Y[..., 1, 1] = 1
    Y[..., 0, 0], Y[..., 0, 2], Y[..., 2, 0], Y[..., 2, 2] = c[..., 1], s[..., 1], -s[..., 1], c[..., 1]
    Z[..., 2, 2] = 1
    Z[..., 0, 0], Z[..., 0, 1], Z[..., 1, 0], Z[..., 1, 1] = c[..., 2], -s[..., 2], s[..., 2], c[..., 2]
    return X, Y, Z


def euler_to_matrix(angles_deg: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from (nod, yaw, roll) in degrees, R = Z·Y·X (see module doc)."""
    X, Y, Z = axis_matrices(angles_deg)
    return Z @ Y @ X


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """(nod, yaw, roll) in degrees (..., 3) from rotation matrices (..., 3, 3) by Eq. 3.21."""
    R = np.asarray(R, dtype=float)
    psi = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    theta = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    phi = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.rad2deg(np.stack([psi, theta, phi], axis=-1))


def rodrigues_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from axis-angle vectors (..., 3) in radians."""
    r = np.asarray(rvec, dtype=float)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    k = np.divide(r, theta, out=np.zeros_like(r), where=theta > 1e-15)
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    th = theta[..., None]
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def matrix_to_rodrigues(R: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (..., 3) in radians from rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    theta = np.arccos(cos)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.sin(theta)
    small = sin < 1e-8
    scale = np.where(small, 0.5, theta / (2 * np.where(small, 1.0, sin)))
    out = w * scale[..., None]
    near_pi = small & (theta > 1.0)
    if np.any(near_pi):  # theta ~ pi: axis from the symmetric part
        for idx in zip(*np.nonzero(np.atleast_1d(near_pi))):
            Ri = np.atleast_3d(R)[idx] if R.ndim > 2 else R
            vals, vecs = np.linalg.eigh((Ri + Ri.T) / 2)
            axis = vecs[:, np.argmax(vals)]
            if R.ndim > 2:
                out[idx] = axis * np.pi
            else:
                out = axis * np.pi
    return out


def angle_between_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle in degrees between rotation matrices (batched)."""
    Rrel = np.swapaxes(Ra, -1, -2) @ Rb
    cos = np.clip((np.trace(Rrel, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    return np.rad2deg(np.arccos(cos))
