"""Frames per second of the monocular pose fit (geometry.monocular.fit: SQPnP start, batched Gauss-Newton with
the shape, covariance, smoothing) against cv2.solvePnP alone (SQPnP and iterative, one call per frame), in the
same run on the same 68-point frames, single-threaded; times are this process's CPU seconds, so frames/s
are per CPU-second of one core (on a shared, loaded machine wall-clock would measure the neighbours).

    python bench/pose_mono.py [--frames 2000] [--points 68]

Prints one JSON object: frames/s of each and the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core
    os.environ.setdefault(_v, "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from capture.synthetic.face import make_face  # noqa: E402
from geometry.camera import Camera  # noqa: E402
from geometry.monocular import fit  # noqa: E402
from geometry.rotations import euler_to_matrix  # noqa: E402
from tracking.face_models import generic_model  # noqa: E402


def frames(T: int, seed: int = 0) -> tuple[Camera, np.ndarray]:
    """A 640 x 480 camera with distortion and T noisy frames of a moving demo face 0.6 m away."""
    rng = np.random.default_rng(seed)
    cam = Camera("bench", np.array([[533.0, 0, 342], [0, 533, 234], [0, 0, 1]]), [-0.29, 0.10, 0.001, 0, 0],
                 width=640, height=480)
    face = make_face("A", rng)
    rot = np.cumsum(rng.normal(0, 0.3, (T, 3)), 0)
    params = np.clip(rng.normal(0.3, 0.3, (T, face.basis.shape[0])), 0, 1)
    shapes = face.deform(params)[:, :68]
    X = shapes @ np.swapaxes(euler_to_matrix(rot), -1, -2) + [0, 0, 600.0]
    return cam, cam.project(X) + rng.normal(0, 0.5, X.shape[:2] + (2,))


def solvepnp_alone(uv: np.ndarray, cam: Camera, obj: np.ndarray, flag: int) -> float:
    """CPU seconds for one cv2.solvePnP per frame (distortion handled by OpenCV)."""
    t0 = time.process_time()
    for x in uv:
        cv2.solvePnP(obj, x, cam.K, cam.dist, flags=flag)
    return time.process_time() - t0


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print it."""
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("--frames", type=int, default=2000)
    a.add_argument("--repeats", type=int, default=3)
    args = a.parse_args(argv)
    cv2.setNumThreads(1)
    cam, uv = frames(args.frames)
    model = generic_model("ibug68")
    fit(uv[:50], cam, model)  # warm up
    t_fit = min(_timed(lambda: fit(uv, cam, model)) for _ in range(args.repeats))
    t_rigid = min(_timed(lambda: fit(uv, cam, model, settings=_rigid())) for _ in range(args.repeats))
    obj = model.reference_mm
    t_sq = min(solvepnp_alone(uv, cam, obj, cv2.SOLVEPNP_SQPNP) for _ in range(args.repeats))
    t_it = min(solvepnp_alone(uv, cam, obj, cv2.SOLVEPNP_ITERATIVE) for _ in range(args.repeats))
    T = len(uv)
    out = {"frames": T, "points": int(uv.shape[1]), "shape_components": model.n_components,
           "fit_fps": T / t_fit, "fit_rigid_fps": T / t_rigid, "solvepnp_sqpnp_fps": T / t_sq,
           "solvepnp_iterative_fps": T / t_it, "fit_vs_sqpnp": t_sq / t_fit, "fit_vs_iterative": t_it / t_fit}
    print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}))
    return 0


def _rigid():
    from geometry.monocular import MonoSettings

    return MonoSettings(shape=False)


def _timed(fn) -> float:
    """CPU seconds of one call (this process, one thread: a loaded machine's other work is not counted)."""
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


if __name__ == "__main__":
    raise SystemExit(main())
