"""Standalone AAM jobs over annotated image files: build a model, fit it and score the normalised error.

Landmark files are paired with images by name: `face.pts` belongs to `face.jpg`, and so do `face_00.pts`,
`face_01.pts` (several faces in one image). NME is the mean point-to-point error over the distance of the
outer eye corners (the markup's normaliser).
"""

from __future__ import annotations

import glob
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from geometry.errors import InputError


def _glob(pattern: str, what: str) -> list[Path]:
    """Sorted files matching a glob, or a clear error when none do."""
    files = sorted(Path(p) for p in glob.glob(pattern, recursive=True))
    if not files:
        raise InputError(f"no {what} match {pattern!r}", hint="check the glob (quote it so the shell leaves it)")
    return files


def pair(images: list[Path], landmarks: list[Path]) -> list[tuple[Path, Path]]:
    """(image, landmark file) pairs: each landmark file goes to the image whose stem prefixes it."""
    by_stem = {p.stem: p for p in images}
    out = []
    for lm in landmarks:
        stem = lm.stem
        img = by_stem.get(stem)
        if img is None and "_" in stem:
            img = by_stem.get(stem.rsplit("_", 1)[0])
        if img is None:
            raise InputError("no image matches this landmark file", path=lm,
                             hint="name it like the image (face.pts or face_00.pts for face.jpg)")
        out.append((img, lm))
    return out


def read_image(path: Path) -> np.ndarray:
    """Read an image file (BGR), clear error if unreadable."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("cannot read this image", path=path, hint="use PNG, JPEG, PPM or another OpenCV format")
    return img


def build_from_files(images: str, landmarks: str, out: str, learn_start: bool = True,
                     **build_args: Any) -> dict[str, Any]:
    """Build and save an AAM from image and landmark globs; returns a summary.

    learn_start: also learn the generic landmarks' offset from these labels (`learn_start_correction`),
    which `aam fit --init detect` applies to its starts."""
    from tracking.aam import model_io
    from tracking.aam.build import build
    from tracking.detect import calibrate_boxes
    from tracking.markup import read_landmarks, scheme_for

    t0 = time.perf_counter()
    pairs = pair(_glob(images, "images"), _glob(landmarks, "landmark files"))
    cache: dict[Path, np.ndarray] = {}
    imgs = [cache.setdefault(i, read_image(i)) for i, _ in pairs]
    shapes = [read_landmarks(lm) for _, lm in pairs]
    counts = {len(s) for s in shapes}
    if len(counts) > 1:
        first = next(lm for (_, lm), s in zip(pairs, shapes, strict=True) if len(s) != len(shapes[0]))
        raise InputError(f"landmark files mix point counts {sorted(counts)}", path=first,
                         hint="one model needs one markup")
    markup = scheme_for(len(shapes[0]))
    model = build(imgs, np.stack(shapes), markup=markup, names=[str(lm) for _, lm in pairs],
                  provenance={"images": [str(i) for i, _ in pairs], "landmarks": [str(lm) for _, lm in pairs]},
                  **build_args)
    matched = calibrate_boxes(model, imgs, np.stack(shapes))
    if learn_start:
        model.start_correction = learn_start_correction(model, imgs, np.stack(shapes))
    model_io.save(model, out)
    c = model.start_correction
    return {"model": str(out), "images": len(pairs), "markup": markup.name,
            "shape_modes": int(len(model.shape_var)),
            "appearance_modes": int(model.levels[0].modes.shape[0]), "detector_matched": matched,
            "start_correction_faces": int(c.faces) if c is not None else 0,
            "seconds": time.perf_counter() - t0}


START_CORRECTION_FACES = 200  # at most this many training faces (evenly spaced) teach the start correction
CROP_MARGIN = 0.6  # ... each seen by the landmarker in a crop this many label-box sides wider on every side


def learn_start_correction(model, imgs: list[np.ndarray], shapes: np.ndarray,
                           max_faces: int = START_CORRECTION_FACES):
    """The generic landmarks' offset from the training labels (tracking.aam.start_correction), learnt by
    running the landmarker (HOG detector only: ~0.06 s a face) around up to max_faces training faces; None
    without the landmarks extra or for a markup other than iBUG 68."""
    from tracking import generic_landmarks
    from tracking.aam import start_correction
    from tracking.detect import iou, landmark_box
    from tracking.markup import IBUG68

    if model.markup.n_points != IBUG68.n_points or not generic_landmarks.available():
        return None
    marker = generic_landmarks.GenericLandmarker(cnn=False)
    idx = np.unique(np.linspace(0, len(imgs) - 1, min(max_faces, len(imgs))).round().astype(int))
    starts = []
    for i in idx:
        box = landmark_box(shapes[i])
        x0, y0 = (int(max(v - CROP_MARGIN * box[2 + k], 0)) for k, v in enumerate(box[:2]))
        x1, y1 = (int(v + (1 + CROP_MARGIN) * box[2 + k]) + 1 for k, v in enumerate(box[:2]))
        faces = marker.faces(imgs[i][y0:y1, x0:x1])  # around the face only: a large photo costs no more
        boxes = np.array([f.box for f in faces]).reshape(-1, 4) + [x0, y0, 0, 0]
        overlap = iou(box, boxes) if len(faces) else np.zeros(1)
        hit = int(np.argmax(overlap))
        starts.append(faces[hit].landmarks + [x0, y0] if overlap[hit] > 0.3 else None)
    normalisers = np.array([float(model.markup.interocular_px(shapes[i])) for i in idx])
    return start_correction.learn(model.mean_shape, starts, shapes[idx], normalisers, source=LANDMARKS_START)


def fit_files(model_path: str, images: str, init: str, landmarks: str | None = None, *, perturb: float = 0.0,
              seed: int = 0, iters: int | None = None, detect_with: str = "auto") -> dict[str, Any]:
    """Fit a model to every (image, landmarks) pair; NME before/after, iterations, convergence, fits/s.

    init "detect": start from face detection alone (see `detect_start`; detect_with picks the kind); the
    face whose box overlaps the scored one most is fitted, faces nothing was found for are listed with nme
    None and counted as missed. The summary's "init" says which start was used.
    """
    from tracking.aam import model_io
    from tracking.aam.fit import Fitter
    from tracking.aam.fit import perturb as perturb_shape
    from tracking.markup import read_landmarks

    model = model_io.load(model_path)
    truth_glob = landmarks or (None if init == "detect" else init)
    if truth_glob is None:
        raise InputError("--init detect needs --truth (ground-truth landmark files) to score against")
    pairs = pair(_glob(images, "images"), _glob(truth_glob, "landmark files"))
    inits = None
    if init != "detect" and landmarks:
        inits = {p.stem: p for p in _glob(init, "init landmark files")}
    fitter = Fitter(model, max_iters=iters)
    detect, how = detect_start(model, detect_with) if init == "detect" else (None, "landmark files")
    rng = np.random.default_rng(seed)
    cache: dict[Path, np.ndarray] = {}
    rows, fit_seconds = [], 0.0
    for img_path, lm_path in pairs:
        img = cache.setdefault(img_path, read_image(img_path))
        gt = model.markup.check(read_landmarks(lm_path), path=lm_path)
        row = {"image": str(img_path), "landmarks": str(lm_path), "nme_init": None, "nme": None}
        rows.append(row)
        if detect is not None:
            start = detect(img, gt)
            if start is None:
                continue
        else:
            src = inits.get(lm_path.stem) if inits else lm_path
            if src is None:
                raise InputError("no init landmark file for this face", path=lm_path)
            start = model.markup.check(read_landmarks(src), path=src)
        if perturb > 0:
            start = perturb_shape(start, perturb, rng)
        t = time.perf_counter()
        r = fit_start(fitter, img, start, how)
        fit_seconds += time.perf_counter() - t
        io = float(model.markup.interocular_px(gt))
        row.update(nme_init=float(np.nanmean(np.linalg.norm(start - gt, axis=1)) / io),
                   nme=float(np.nanmean(np.linalg.norm(r.shape - gt, axis=1)) / io),
                   iterations=int(r.iterations), converged=bool(r.converged), hit_cap=bool(r.hit_cap))
    return {"images": rows, "summary": {"init": how, **_fit_summary(rows, fit_seconds)}}


DETECT_WITH = ("auto", "landmarks", "box")
BOX_START = " box + mean shape, best of 7 restarts"
LANDMARKS_START = "generic landmarks (dlib HOG detector + 68-point predictor)"


LANDMARKS_MIN_GAIN = 0.05  # a fit from generic landmarks is kept only if it lowers its error this much


def fit_start(fitter, img: np.ndarray, start: np.ndarray, how: str):
    """Fit from a start as its kind needs (see `landmarks_fit` for generic landmarks); a box's mean shape from
    the best of 7 restarts about it (the box relation is a median: 0.094 -> 0.080, 7x the time); landmark
    files coarse to fine."""
    from tracking.aam.fit import restarts

    if how == LANDMARKS_START:
        return landmarks_fit(fitter, img, start)
    if how.endswith(BOX_START):
        return fitter.fit_best(img, restarts(start))
    return fitter.fit(img, start)


def landmarks_fit(fitter, img: np.ndarray, start: np.ndarray, min_gain: float = LANDMARKS_MIN_GAIN):
    """A fit from generic landmarks: the start moved by the model's learnt start correction (if it has one),
    then fitted coarse to fine; the fit's shape is kept only where it lowers the fit error by min_gain
    (relative) from the corrected start, else the corrected start is the result (kept_start).

    Why: such a start is already close (AFW: NME ~0.03 median), closer than the AAM's own accuracy on
    unseen faces, and a fit that lowers its error by a little moves good starts away from the labels (AFW,
    two folds: 0.0500 -> 0.0521 and 0.0453 -> 0.0472 unguarded); where the error falls by 5 % or more the
    start was off and the fit helps (with the correction: 0.0483 -> 0.0475, 0.0432 -> 0.0426).
    """
    import dataclasses

    from tracking.aam import start_correction

    model = fitter.model
    c = model.start_correction
    moved = start_correction.apply(c, model.mean_shape, start) if c is not None else np.asarray(start, float)
    r = fitter.fit(img, moved)
    if r.start_error - r.error >= min_gain * r.start_error:
        return r
    from tracking.aam.model import apply_affine, normalising_similarity

    params, maha = fitter._params(apply_affine(normalising_similarity(moved, model.mean_shape), moved))
    return dataclasses.replace(r, shape=moved, error=r.start_error, params=params, mahalanobis=maha, kept_start=True)


def detect_start(model, use: str = "auto"):
    """(start(image, truth) -> landmarks (n, 2) px or None, how): a fit's start from face detection alone.

    "landmarks": the generic 68-point landmarks (dlib's HOG detector and shape predictor, the optional
    `landmarks` extra; iBUG 68 models only); "box": the model's mean shape placed in the detected box by the
    box relation it learnt (dlib's HOG detector where dlib imports, else the Haar cascades); "auto": the
    landmarks where they can be had, else the box. Of several faces, the one overlapping `truth` most.
    """
    from tracking import generic_landmarks
    from tracking.detect import FaceDetector, initial_detector, iou, landmark_box, shape_from_box
    from tracking.markup import IBUG68

    if use not in DETECT_WITH:
        raise InputError(f"unknown detection start {use!r}", hint=f"choose one of {', '.join(DETECT_WITH)}")
    ibug = model.markup.n_points == IBUG68.n_points
    if use == "landmarks" and not (ibug and generic_landmarks.available()):
        raise InputError("--detect-with landmarks needs an iBUG 68-point model and the landmarks extra",
                         hint=generic_landmarks.INSTALL_HINT if ibug else "use --detect-with box")
    if use != "box" and ibug and generic_landmarks.available():
        marker = generic_landmarks.GenericLandmarker()

        def from_landmarks(img: np.ndarray, gt: np.ndarray) -> np.ndarray | None:
            faces = marker.faces(img)
            if not faces:
                return None
            return faces[int(np.argmax(iou(landmark_box(gt), np.array([f.box for f in faces]))))].landmarks
        return from_landmarks, LANDMARKS_START
    detector = initial_detector()
    if detector.name not in model.parameters.get("box_to_shape", {}):  # the model learnt the cascades' boxes only
        detector = FaceDetector(min_face_px=20)

    def from_box(img: np.ndarray, gt: np.ndarray) -> np.ndarray | None:
        boxes = detector.detect(img)
        if len(boxes) == 0:
            return None
        return shape_from_box(model, boxes[int(np.argmax(iou(landmark_box(gt), boxes)))], detector.name)
    return from_box, f"{detector.name}{BOX_START}"


def _fit_summary(rows: list[dict], fit_seconds: float) -> dict[str, Any]:
    """Means over the fitted faces: NME before/after, improved and converged fractions, fits/s, misses."""
    done = [r for r in rows if r["nme"] is not None]
    if not done:
        raise InputError("no face was fitted (no face detected in any image)",
                         hint="start from landmark files instead of --init detect")
    nme = np.array([r["nme"] for r in done])
    nme0 = np.array([r["nme_init"] for r in done])
    return {"nme_init_mean": float(nme0.mean()), "nme_mean": float(nme.mean()), "nme_median": float(np.median(nme)),
            "improved_fraction": float(np.mean(nme < nme0)),
            "converged_fraction": float(np.mean([r["converged"] for r in done])),
            "fits_per_s": len(done) / max(fit_seconds, 1e-9), "fits": len(done), "missed": len(rows) - len(done)}
