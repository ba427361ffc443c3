"""Benchmark: triangulation points/s and pose separation frames/s, each beside a per-frame peer in the same run.

Peers: cv2.undistortPoints + cv2.triangulatePoints called per frame (two views, linear only), and a
per-frame Kabsch SVD + scipy.spatial.transform (Rotation.align_vectors) loop. One core (BLAS threads = 1).
Triangulation rates are CPU time (process_time, best of 3), which a busy shared machine disturbs far less
than wall time; the ratios compare runs of the same process.
Usage: .venv/bin/python bench/reconstruct.py [--frames N]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
cv2.setNumThreads(1)

from test_recon_fixtures import STABLE, face, motion, rig, world_shapes  # noqa: E402

from geometry.pose import neutral_reference, separate  # noqa: E402
from geometry.rotations import euler_to_matrix  # noqa: E402
from geometry.triangulate import triangulate  # noqa: E402


def best_of(fn, repeats: int = 3, clock=time.perf_counter) -> float:
    """Fastest time of `repeats` calls (s) on `clock` (wall by default, time.process_time for CPU)."""
    best = np.inf
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def cv2_pairwise(cams, uv) -> np.ndarray:
    """Peer: per frame, undistort both views with OpenCV and cv2.triangulatePoints (left-centre pair)."""
    a, b = cams[0], cams[1]
    Pa = np.hstack([a.R, a.t[:, None]])
    Pb = np.hstack([b.R, b.t[:, None]])
    out = np.empty(uv.shape[1:3] + (3,))
    for f in range(uv.shape[1]):
        xa = cv2.undistortPoints(uv[0, f].reshape(-1, 1, 2), a.K, a.dist).reshape(-1, 2).T
        xb = cv2.undistortPoints(uv[1, f].reshape(-1, 1, 2), b.K, b.dist).reshape(-1, 2).T
        X = cv2.triangulatePoints(Pa, Pb, xa, xb)
        out[f] = (X[:3] / X[3]).T
    return out


def loop_separation(shapes: np.ndarray, ref: np.ndarray, stable: list[int]) -> np.ndarray:
    """Peer: per frame Kabsch by np.linalg.svd and Euler angles by scipy."""
    src = ref[stable]
    angles = np.empty((len(shapes), 3))
    for f, s in enumerate(shapes):
        dst = s[stable]
        mu = dst.mean(0)
        H = (dst - mu).T @ (src - src.mean(0))
        U, _, Vt = np.linalg.svd(H)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
        R = U @ D @ Vt
        angles[f] = Rotation.from_matrix(R).as_euler("ZYX", degrees=True)[::-1]
        _ = (s - mu) @ R  # deformation in the head frame
    return angles


def scipy_separation(shapes: np.ndarray, ref: np.ndarray, stable: list[int]) -> np.ndarray:
    """Peer: per frame Rotation.align_vectors on centred stable points."""
    src = ref[stable] - ref[stable].mean(0)
    angles = np.empty((len(shapes), 3))
    for f, s in enumerate(shapes):
        dst = s[stable] - s[stable].mean(0)
        rot, _ = Rotation.align_vectors(dst, src)
        angles[f] = rot.as_euler("ZYX", degrees=True)[::-1]
    return angles


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=5000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    cams = rig()
    head = face(rng)
    ang, trans = motion(rng, args.frames)
    world = world_shapes(head, ang, trans)
    uv = np.stack([c.project(world) for c in cams]) + rng.normal(size=(3,) + world.shape[:2] + (2,)) * 0.3
    npts = args.frames * 68

    ours3 = triangulate(cams, uv)
    cpu = time.process_time
    t3 = best_of(lambda: triangulate(cams, uv), clock=cpu)
    t2 = best_of(lambda: triangulate(cams[:2], uv[:2]), clock=cpu)
    t2lin = best_of(lambda: triangulate(cams[:2], uv[:2], refine_iterations=0), clock=cpu)
    peer_pts = cv2_pairwise(cams, uv)
    tp = best_of(lambda: cv2_pairwise(cams, uv), 1, clock=cpu)
    ours2 = triangulate(cams[:2], uv[:2], refine_iterations=0).points_mm
    print(f"triangulation, {npts} points ({args.frames} frames x 68), one core, CPU time")
    print(f"  ours, 3 views + refinement + outlier test : {npts / t3:12.0f} points/s")
    print(f"  ours, 2 views + refinement                : {npts / t2:12.0f} points/s")
    print(f"  ours, 2 views linear                      : {npts / t2lin:12.0f} points/s")
    print(f"  cv2.undistortPoints+triangulatePoints/frame: {npts / tp:12.0f} points/s")
    print(f"  ratio ours(2 views, linear) / cv2 per frame: {tp / t2lin:8.1f}x")
    print(f"  ratio ours(3 views, refined) / cv2 per frame: {tp / t3:7.1f}x")
    print(f"  ratio ours(3 views, refined) / ours(2 views, refined): {t2 / t3:5.2f} (cost of the third view)")
    e3 = np.linalg.norm(ours3.points_mm - world, axis=-1).mean()
    e_cv = np.linalg.norm(peer_pts - world, axis=-1).mean()
    print(f"  agreement ours(2, linear) vs cv2: {np.abs(ours2 - peer_pts).max():.2e} mm max; "
          f"error vs truth: ours 3 views {e3:.3f} mm, cv2 pair {e_cv:.3f} mm")

    ang[:20], trans[:20] = 0.0, 0.0
    shapes = world_shapes(head, ang, trans)
    ref = neutral_reference(shapes, 0, 20)
    stable = list(STABLE)
    tsep = best_of(lambda: separate(shapes, ref, stable))
    nloop = min(args.frames, 2000)
    tloop = best_of(lambda: loop_separation(shapes[:nloop], ref, stable), 1) * args.frames / nloop
    tsci = best_of(lambda: scipy_separation(shapes[:nloop], ref, stable), 1) * args.frames / nloop
    pose = separate(shapes, ref, stable)
    check = loop_separation(shapes[:100], ref, stable)
    print(f"pose separation, {args.frames} frames x 68 points, one core")
    print(f"  ours, batched (polar Newton / SVD)   : {args.frames / tsep:12.0f} frames/s")
    print(f"  per-frame np.linalg.svd + scipy Euler: {args.frames / tloop:12.0f} frames/s")
    print(f"  per-frame Rotation.align_vectors     : {args.frames / tsci:12.0f} frames/s")
    print(f"  ratio ours / per-frame SVD loop      : {tloop / tsep:8.1f}x")
    print(f"  ratio ours / scipy align_vectors loop: {tsci / tsep:8.1f}x")
    print(f"  agreement: {np.abs(pose.angles_deg[:100] - check).max():.2e} deg; vs truth "
          f"{np.abs(pose.angles_deg - ang).max():.2e} deg; R check "
          f"{np.abs(pose.rotation - euler_to_matrix(ang)).max():.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
