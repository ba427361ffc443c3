"""Benchmark: `aam fit --init detect` from generic landmarks on held-out real faces, in K folds.

The 337 AFW faces of ../shared/data/faces/300w-afw (manual iBUG 68 labels) are split into K folds by photo
(faces of one photo stay in one fold). For each fold a model is built from the other folds as `aam build
--images --landmarks` builds it (CLI defaults: 2 levels, IGO features, 70 px; no mirror images), with the
start correction learnt from the generic landmarker on those training images, and the fold's faces are
fitted from face detection alone as `aam fit --init detect` does it (app.jobs.aam.detect_start and
fit_start). NME: the mean point error over the outer-eye-corner distance (iBUG points 36 and 45), the same
as `aam fit` reports. Side by side on the same starts: the fit as it was before (finest level, unguarded
by gain, no correction) and the correction alone. Fits per CPU second of one thread.
Run: .venv/bin/python bench/aam_detect.py [--folds 3] [--json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import zlib  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

AFW = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faces" / "300w-afw"


def nme(shape: np.ndarray, truth: np.ndarray) -> float:
    """Mean point error over the outer-eye-corner distance (iBUG points 36 and 45)."""
    return float(np.linalg.norm(shape - truth, axis=1).mean() / np.linalg.norm(truth[36] - truth[45]))


def summary(start: list[float], end: list[float], cpu_s: float | None = None) -> dict:
    """Mean and median NME start -> end, the fraction of faces that ended closer, fits per CPU s."""
    a, b = np.array(start), np.array(end)
    out = {"faces": len(a), "nme_start": float(a.mean()), "nme_start_median": float(np.median(a)),
           "nme_end": float(b.mean()), "nme_end_median": float(np.median(b)), "improved": float(np.mean(b < a))}
    if cpu_s is not None:
        out["fits_per_cpu_s"] = len(a) / max(cpu_s, 1e-9)
    return out


def run_fold(images: list, shapes: np.ndarray, tr: np.ndarray, te: np.ndarray) -> dict:
    """Build from faces tr, fit faces te from detection alone: {variant: summary}."""
    from app.jobs.aam import LANDMARKS_START, detect_start, fit_start, learn_start_correction
    from tracking.aam import start_correction
    from tracking.aam.build import build
    from tracking.aam.fit import Fitter
    from tracking.markup import IBUG68

    t0 = time.process_time()
    model = build([images[i] for i in tr], shapes[tr], markup=IBUG68, features="igo", levels=2, ref_width_px=70)
    model.start_correction = learn_start_correction(model, [images[i] for i in tr], shapes[tr])
    build_s = time.process_time() - t0
    start, how = detect_start(model, "landmarks")
    assert how == LANDMARKS_START
    found = [(i, s) for i in te if (s := start(images[i], shapes[i])) is not None]
    fitter = Fitter(model)
    n0 = [nme(s, shapes[i]) for i, s in found]
    t0 = time.process_time()
    ours = [nme(fit_start(fitter, images[i], s, how).shape, shapes[i]) for i, s in found]
    ours_s = time.process_time() - t0
    t0 = time.process_time()
    before = [nme(fitter.fit(images[i], s, start_level=0).shape, shapes[i]) for i, s in found]
    before_s = time.process_time() - t0
    c = model.start_correction
    moved = [nme(start_correction.apply(c, model.mean_shape, s), shapes[i]) for i, s in found]
    return {"train_faces": len(tr), "test_faces": len(te), "correction_faces": c.faces if c else 0,
            "build_cpu_s": build_s, "ours": summary(n0, ours, ours_s),
            "before (finest level, unguarded)": summary(n0, before, before_s), "correction alone": summary(n0, moved)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--folds", type=int, default=2, help="cross-validation folds by photo (default 2)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    import cv2

    from tracking import generic_landmarks
    from tracking.markup import read_pts

    cv2.setNumThreads(1)
    if not AFW.is_dir():
        sys.exit(f"{AFW} is not present")
    if not generic_landmarks.available():
        sys.exit("needs the landmarks extra (dlib-bin, face-recognition-models)")
    pts = sorted(AFW.glob("*.pts"))
    images = [cv2.imread(str(p.with_suffix(".jpg"))) for p in pts]
    shapes = np.stack([read_pts(p) for p in pts])
    fold = np.array([zlib.crc32(p.stem.rsplit("_", 1)[0].encode()) % args.folds for p in pts])
    out = {"folds": []}
    for k in range(args.folds):
        r = run_fold(images, shapes, np.flatnonzero(fold != k), np.flatnonzero(fold == k))
        out["folds"].append(r)
        if not args.json:
            print(f"fold {k}: model from {r['train_faces']} faces (start correction from {r['correction_faces']}), "
                  f"{r['test_faces']} held out, build {r['build_cpu_s']:.1f} CPU s", flush=True)
            for name in ("ours", "before (finest level, unguarded)", "correction alone"):
                s = r[name]
                rate = f", {s['fits_per_cpu_s']:.0f} fits/CPU s" if "fits_per_cpu_s" in s else ""
                print(f"  {name:34s} {s['faces']:4d} faces: NME {s['nme_start']:.4f} -> {s['nme_end']:.4f} "
                      f"(median {s['nme_start_median']:.4f} -> {s['nme_end_median']:.4f}), "
                      f"{100 * s['improved']:.0f} % improved{rate}", flush=True)
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
