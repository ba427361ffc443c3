"""Pinhole camera with Brown-Conrady distortion (k1 k2 p1 p2 k3), as OpenCV models it.

World -> camera: x_cam = R @ X_world + t (mm). Pixels: u = fx*x'' + skew*y'' + cx, v = fy*y'' + cy,
where (x'', y'') are the distorted normalised coordinates. Everything is batched over points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Camera:
    """One calibrated camera: intrinsics K (3x3), distortion (5,), extrinsics R (3x3), t (3,) in mm."""

    name: str
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    width: int = 0
    height: int = 0

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=float).reshape(3, 3)
        d = np.zeros(5)
        given = np.asarray(self.dist, dtype=float).ravel()[:5]
        d[: given.size] = given
        self.dist = d
        self.R = np.asarray(self.R, dtype=float).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=float).reshape(3)

    @property
    def centre_mm(self) -> np.ndarray:
        """Optical centre in world coordinates (mm)."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix K [R | t] (ignores distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> camera-frame points (..., 3)."""
        return np.asarray(points_world, float) @ self.R.T + self.t

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """World points (..., 3) in mm -> distorted pixel coordinates (..., 2)."""
        pc = self.to_camera(points_world)
        xy = pc[..., :2] / pc[..., 2:3]
        return self.normalised_to_pixels(distort(xy, self.dist))

    def depth(self, points_world: np.ndarray) -> np.ndarray:
        """Depth along the optical axis (mm) of world points (...,3)."""
        return self.to_camera(points_world)[..., 2]

    def normalised_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Distorted normalised coordinates (..., 2) -> pixels (..., 2)."""
        K = self.K
        u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
        v = K[1, 1] * xy[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def pixels_to_normalised(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> distorted normalised coordinates (..., 2)."""
        K = self.K
        uv = np.asarray(uv, float)
        y = (uv[..., 1] - K[1, 2]) / K[1, 1]
        x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=-1)

    def undistort_points(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> ideal (undistorted) normalised coordinates (..., 2); NaN stays NaN."""
        return undistort(self.pixels_to_normalised(uv), self.dist)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions in world coordinates (..., 3) through pixels (..., 2)."""
        xy = self.undistort_points(uv)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1) @ self.R
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def to_dict(self) -> dict:
        """Plain-types representation (for TOML/JSON)."""
        return {
            "name": self.name, "K": self.K.tolist(), "dist": self.dist.tolist(), "R": self.R.tolist(),
            "t": self.t.tolist(), "width": int(self.width), "height": int(self.height),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        """Inverse of to_dict."""
        return cls(name=d["name"], K=np.array(d["K"]), dist=np.array(d.get("dist", np.zeros(5))),
                   R=np.array(d.get("R", np.eye(3))), t=np.array(d.get("t", np.zeros(3))),
                   width=int(d.get("width", 0)), height=int(d.get("height", 0)))


def _terms(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radial factor and tangential offsets (dx, dy) of the Brown-Conrady model at ideal (x, y).

    `dist` is (5,) or (..., 5) broadcasting against x: one model for every camera, point and solver.
    """
    k1, k2, p1, p2, k3 = np.moveaxis(np.asarray(dist, float)[..., :5], -1, 0)
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return radial, dx, dy


def distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply Brown-Conrady distortion to ideal normalised coordinates (..., 2); dist (5,) or (..., 5)."""
    x, y = xy[..., 0], xy[..., 1]
    radial, dx, dy = _terms(x, y, dist)
    return np.stack([x * radial + dx, y * radial + dy], axis=-1)


def undistort_xy(xd: np.ndarray, yd: np.ndarray, dist: np.ndarray, tol: float = 1e-13,
                 max_iter: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Ideal normalised x, y from finite distorted ones xd, yd (...): the one inverse of `distort`, by Newton's
    method on the Brown-Conrady map (its symmetric 2x2 Jacobian in closed form), from the distorted point (the
    root cv2.undistortPoints' fixed-point iteration approaches). Newton converges quadratically, so it stops
    once the largest step's square (times 10, the error it leaves) is below `tol`: 2-3 steps. dist (5,) or
    (5, ...) broadcasting against xd (e.g. (5, V, 1) for views (V, N))."""
    k1, k2, p1, p2, k3 = np.asarray(dist, float)[:5]
    x, y = xd, yd
    if not np.any(dist):
        return x.copy(), y.copy()
    a1, a2, a6, b2, b6 = 2 * k1, 4 * k2, 6 * k3, 2 * p2, 6 * p2
    q2, q6 = 2 * p1, 6 * p1
    for it in range(max_iter):
        xx, yy, xy2 = x * x, y * y, x * y
        r2 = xx + yy
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dr = a1 + r2 * (a2 + a6 * r2)  # 2 d(radial)/d(r2)
        ex = xd - x * radial - q2 * xy2 - p2 * (r2 + 2 * xx)
        ey = yd - y * radial - p1 * (r2 + 2 * yy) - b2 * xy2
        jxx = radial + xx * dr + q2 * y + b6 * x
        jyy = radial + yy * dr + q6 * y + b2 * x
        jxy = xy2 * dr + q2 * x + b2 * y
        idet = 1.0 / (jxx * jyy - jxy * jxy)
        dx = (jyy * ex - jxy * ey) * idet
        dy = (jxx * ey - jxy * ex) * idet
        x = x + dx
        y = y + dy
        if it and 10 * max(np.abs(dx).max(initial=0.0), np.abs(dy).max(initial=0.0)) ** 2 < tol:
            break
    return x, y


def undistort(xy_d: np.ndarray, dist: np.ndarray, tol: float = 1e-13) -> np.ndarray:
    """Ideal normalised coordinates (..., 2) from distorted ones (..., 2), NaN staying NaN (see undistort_xy)."""
    xy_d = np.asarray(xy_d, float)
    finite = np.isfinite(xy_d).all(-1)
    x, y = undistort_xy(np.where(finite, xy_d[..., 0], 0.0), np.where(finite, xy_d[..., 1], 0.0), dist, tol)
    out = np.stack([x, y], axis=-1)
    out[~finite] = np.nan
    return out


def look_at(centre_mm: np.ndarray, target_mm: np.ndarray, down: np.ndarray = (0, -1, 0)) -> tuple:
    """(R, t) of a camera at centre_mm looking at target_mm; world vector `down` appears downward in the image."""
    c = np.asarray(centre_mm, float)
    z = np.asarray(target_mm, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(np.asarray(down, float), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c
