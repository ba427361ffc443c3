"""Benchmark: our batched 3-view triangulation (outlier rejection + refinement) beside pycolmap's, same points.

Why it exists: pycolmap was a declared dependency that nothing imported. Issue 20 asked to use it where it
is best (robust multi-view triangulation) or drop it with the measurement that says why. Both solvers get the
same three distorted cameras (k1 k2 p1 p2, k3 = 0: COLMAP's OPENCV model) 1 m from the head and the same landmark
observations: 0.3 px noise everywhere and, on 5 % of points, one view displaced by 25 px (a wrong landmark).
  * ours: geometry.triangulate.triangulate over all points at once (one call);
  * pycolmap.estimate_triangulation: LO-RANSAC per point (its robust multi-view triangulation);
  * pycolmap.triangulate_multi_view_point: its linear multi-view solve per point (undistorted rays given).
Prints points/s, the ratio, and the 3D error (mm, median and 99th percentile) of each. One core.
Usage: .venv/bin/python bench/pycolmap_triangulation.py [--points N]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_recon_fixtures import rig  # noqa: E402

from geometry.camera import undistort  # noqa: E402
from geometry.triangulate import triangulate  # noqa: E402


def observations(cams, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(points N x 3 mm near the face position, uv 3 x N x 2 px with noise and 5 % one-view outliers)."""
    X = rng.normal(0, 60, (n, 3)) + [0, 0, 0]
    uv = np.stack([c.project(X) for c in cams]) + rng.normal(0, 0.3, (len(cams), n, 2))
    bad = rng.random(n) < 0.05
    view = rng.integers(0, len(cams), n)
    uv[view[bad], np.nonzero(bad)[0]] += rng.normal(0, 25 / np.sqrt(2), (bad.sum(), 2))
    return X, uv


def ours(cams, uv: np.ndarray) -> np.ndarray:
    """Our batched solve: linear, outlier view rejection, one refinement step."""
    return triangulate(cams, uv, refine_iterations=1, outlier_px=4.0).points_mm


def colmap_objects(cams):
    """pycolmap cameras (OPENCV model) and world-to-camera poses for our cameras."""
    import pycolmap

    pc = [pycolmap.Camera(model="OPENCV", width=c.width, height=c.height,
                          params=[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2], *c.dist[:4]]) for c in cams]
    poses = [pycolmap.Rigid3d(pycolmap.Rotation3d(c.R), c.t) for c in cams]
    return pc, poses


def colmap_ransac(cams, uv: np.ndarray) -> np.ndarray:
    """pycolmap's LO-RANSAC triangulation, one call per point (max error 2 px in angle)."""
    import pycolmap

    pc, poses = colmap_objects(cams)
    opt = pycolmap.EstimateTriangulationOptions()
    opt.ransac.max_error = 2.0 / cams[0].K[0, 0]
    out = np.full((uv.shape[1], 3), np.nan)
    for i in range(uv.shape[1]):
        r = pycolmap.estimate_triangulation(uv[:, i], poses, pc, opt)
        if r is not None:
            out[i] = r["xyz"]
    return out


def colmap_linear(cams, uv: np.ndarray) -> np.ndarray:
    """pycolmap's linear multi-view point from undistorted bearing rays, one call per point."""
    import pycolmap

    mats = [np.hstack([c.R, c.t[:, None]]) for c in cams]
    rays = []
    for c, p in zip(cams, uv, strict=True):
        xy = (p - c.K[:2, 2]) / np.diag(c.K)[:2]
        n = undistort(xy, c.dist)
        r = np.column_stack([n, np.ones(len(n))])
        rays.append(r / np.linalg.norm(r, axis=1, keepdims=True))
    rays = np.stack(rays, 1)
    out = np.full((uv.shape[1], 3), np.nan)
    for i in range(uv.shape[1]):
        r = pycolmap.triangulate_multi_view_point(mats, rays[i])
        if r is not None:
            out[i] = np.ravel(r)
    return out


def timed(fn, *a) -> tuple[np.ndarray, float]:
    """(result, seconds) of the fastest of three calls."""
    best, res = np.inf, None
    for _ in range(3):
        t0 = time.perf_counter()
        res = fn(*a)
        best = min(best, time.perf_counter() - t0)
    return res, best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    cams = rig()          # k3 = 0, so the OPENCV model is the same lens
    X, uv = observations(cams, args.points, rng)
    rows = []
    for name, fn in (("ours (batched, outlier rejection + refine)", ours),
                     ("pycolmap estimate_triangulation (LO-RANSAC)", colmap_ransac),
                     ("pycolmap triangulate_multi_view_point (linear)", colmap_linear)):
        P, s = timed(fn, cams, uv)
        e = np.linalg.norm(P - X, axis=1)
        rows.append((name, args.points / s, np.nanmedian(e), np.nanpercentile(e, 99), np.isnan(e).mean()))
    base = rows[0][1]
    print(f"{'solver':50s} {'points/s':>12s} {'ours/it':>8s} {'median mm':>10s} {'p99 mm':>8s} {'failed':>7s}")
    for name, pps, med, p99, fail in rows:
        print(f"{name:50s} {pps:12,.0f} {base / pps:8.1f} {med:10.3f} {p99:8.3f} {fail:7.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
