"""Euler angles (nod ψ about x, yaw θ about y, roll φ about z, degrees) <-> rotation matrices, on scipy.

Convention (thesis Eq. 3.19-3.21, named EULER_SEQ). The thesis writes R = X·Y·Z and extracts the angles with
ψ = atan2(r32, r33), θ = -asin(r31), φ = atan2(r21, r11): the rotations about x, then y, then z applied to a
column vector in that order, i.e. the product R = Z·Y·X, which is scipy's extrinsic sequence "xyz". With it
Eq. 3.21 is exact: angles -> matrix -> angles round-trips to machine precision for |θ| < 90°.
All functions are batched over leading axes; matrices with NaN (frames without a pose) give NaN.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

EULER_SEQ = "xyz"  # scipy: extrinsic x (nod), then y (yaw), then z (roll) = the matrix Z·Y·X (Eq. 3.21)


def axis_matrices(angles_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three elementary rotations X(ψ), Y(θ), Z(φ) (Eq. 3.19) for angles (..., 3) in degrees."""
    a = np.asarray(angles_deg, dtype=float)
    out = []
    for i, axis in enumerate("xyz"):
        out.append(Rotation.from_euler(axis, a[..., i], degrees=True).as_matrix())
    return out[0], out[1], out[2]


def _rotations(R: np.ndarray) -> tuple[Rotation | None, np.ndarray]:
    """scipy Rotations of the finite matrices among R (..., 3, 3) and the mask (...) of which those are."""
    R = np.asarray(R, dtype=float)
    ok = np.isfinite(R).all(axis=(-1, -2))
    return (Rotation.from_matrix(R[ok]) if ok.any() else None), ok


def _fill(values: np.ndarray | None, ok: np.ndarray, width: int) -> np.ndarray:
    """(..., width) array holding `values` where ok and NaN elsewhere."""
    out = np.full(ok.shape + (width,), np.nan)
    if values is not None:
        out[ok] = values
    return out


def euler_to_matrix(angles_deg: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from (nod, yaw, roll) in degrees, R = Z·Y·X (EULER_SEQ)."""
    return Rotation.from_euler(EULER_SEQ, np.asarray(angles_deg, dtype=float), degrees=True).as_matrix()


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """(nod, yaw, roll) in degrees (..., 3) from rotation matrices (..., 3, 3) by Eq. 3.21 (NaN in, NaN out)."""
    rot, ok = _rotations(R)
    return _fill(None if rot is None else rot.as_euler(EULER_SEQ, degrees=True), ok, 3)


def rodrigues_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from axis-angle vectors (..., 3) in radians."""
    return Rotation.from_rotvec(np.asarray(rvec, dtype=float)).as_matrix()


def matrix_to_rodrigues(R: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (..., 3) in radians from rotation matrices (..., 3, 3)."""
    rot, ok = _rotations(R)
    return _fill(None if rot is None else rot.as_rotvec(), ok, 3)


def angle_between_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle in degrees between rotation matrices (batched)."""
    rot, ok = _rotations(np.swapaxes(Ra, -1, -2) @ Rb)
    return _fill(None if rot is None else np.rad2deg(rot.magnitude())[..., None], ok, 1)[..., 0]


def mean_rotation(R: np.ndarray) -> np.ndarray:
    """The chordal L2 mean rotation (3, 3) of rotation matrices (..., 3, 3) (Rotation.mean), ignoring NaN ones;
    NaN if there are none."""
    rot, _ = _rotations(np.asarray(R, float).reshape(-1, 3, 3))
    return np.full((3, 3), np.nan) if rot is None else rot.mean().as_matrix()
