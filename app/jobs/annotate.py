"""Annotation jobs shared by the CLI and the Tracking panel: import landmark files as annotations, propose
generic landmarks on frames spread over a stream's appearance (kind `auto`), detect landmarks on image files,
and build a camera's AAM from the project's own annotations.

Frames are on the take clock (a camera that starts late has its video frame = take frame - offset).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from app.jobs.base import JobContext
from geometry.errors import InputError

FACE_CROP_PX = 24  # side of the grey face crop whose pixels describe a frame's appearance


def frame_index(path: Path) -> int:
    """The frame a landmark file belongs to: the last integer in its name (frame_0012.pts -> 12)."""
    found = re.findall(r"\d+", Path(path).stem)
    if not found:
        raise InputError("no frame number in the landmark file's name", path=path,
                         hint="name files by frame, e.g. frame_0012.pts")
    return int(found[-1])


def _stream(project, take: str, camera: str):
    """(take, camera's media ref) with clear errors for unknown names."""
    tk = project.take(take)
    if camera not in tk.cameras:
        raise InputError(f"take {take} has no camera {camera!r}", hint=f"cameras are {sorted(tk.cameras)}")
    return tk, tk.cameras[camera]


def import_landmarks(ctx: JobContext, project, take: str, camera: str, pattern: str) -> dict[str, Any]:
    """Add one .pts/.ljson file per frame as manual annotations of a stream (journalled); a summary."""
    from app.jobs.aam import _glob
    from tracking.annotations import annotate
    from tracking.markup import project_markup, read_landmarks

    tk, _ = _stream(project, take, camera)
    markup = project_markup(project)
    files = _glob(pattern, "landmark files")
    frames = [frame_index(p) for p in files]
    for p, fr in zip(files, frames):
        if not 0 <= fr < tk.frames:
            raise InputError(f"frame {fr} is outside take {take} (0-{tk.frames - 1})", path=p)
    twice = sorted({f for f in frames if frames.count(f) > 1})
    if twice:
        raise InputError(f"two landmark files name frame {twice[0]}", hint="keep one file per frame")
    spec = project.config.rig.camera(camera)
    checked = [inside_image(markup.check(read_landmarks(p), p), spec.width, spec.height, p) for p in files]
    for i, (pts, fr) in enumerate(zip(checked, frames)):
        annotate(project, take, camera, fr, pts, int(tk.frames), kind="manual")
        ctx.report((i + 1) / len(files), f"imported frame {fr}")
    return {"take": take, "camera": camera, "imported": len(files), "frames": sorted(frames)}


IMAGE_MARGIN = 0.5  # an annotation may reach half the frame's size beyond its edges (a face partly out of view)


def inside_image(pts: np.ndarray, width_px: int, height_px: int, path: Any) -> np.ndarray:
    """`pts` (M x 2 px) refused unless finite where given and inside the camera's frame plus IMAGE_MARGIN."""
    xy = np.asarray(pts, np.float64)
    given = xy[~np.isnan(xy).any(axis=1)] if xy.ndim == 2 else xy
    lo = -IMAGE_MARGIN * np.array([width_px, height_px])
    hi = (1 + IMAGE_MARGIN) * np.array([width_px, height_px])
    if not np.isfinite(given).all() or (given < lo).any() or (given > hi).any():
        raise InputError(f"landmarks lie beyond the {width_px} x {height_px} px frame (allowed "
                         f"{lo[0]:g}..{hi[0]:g} x {lo[1]:g}..{hi[1]:g} px)", path=path,
                         hint="check the file belongs to this camera and is in pixels")
    return pts


def sample_faces(ctx: JobContext, project, take: str, camera: str, max_samples: int = 300,
                 landmarker=None) -> tuple[list[int], list[np.ndarray], list[np.ndarray]]:
    """Generic landmarks on up to `max_samples` frames spread evenly over a stream: (take-clock frames with a
    face, their landmarks (68, 2) px, their face-crop appearance vectors)."""
    import cv2

    from capture.media import VideoReader
    from tracking.generic_landmarks import GenericLandmarker

    tk, ref = _stream(project, take, camera)
    marker = landmarker or GenericLandmarker()
    frames, shapes, looks = [], [], []
    with VideoReader(project.resolve(ref.path)) as reader:
        local = np.unique(np.linspace(0, len(reader) - 1, min(max_samples, len(reader))).round().astype(int))
        for i, v in enumerate(local):
            img = reader.frame(int(v))
            found = marker.faces(img)
            if found:
                grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
                frames.append(int(v) + int(ref.offset_frames))
                shapes.append(found[0].landmarks)
                looks.append(_appearance(grey, found[0].landmarks))
            ctx.report((i + 1) / len(local), f"detecting faces in {take}/{camera}")
    return frames, shapes, looks


def _appearance(grey: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """A face's look as a vector: the landmark box cropped, resized to FACE_CROP_PX, zero mean, unit norm."""
    import cv2

    lo = np.floor(landmarks.min(0)).astype(int).clip(0)
    hi = np.ceil(landmarks.max(0)).astype(int) + 1
    crop = grey[lo[1]:hi[1], lo[0]:hi[0]]
    if crop.size == 0:
        return np.zeros(FACE_CROP_PX ** 2, np.float32)
    v = cv2.resize(crop, (FACE_CROP_PX, FACE_CROP_PX), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    v -= v.mean()
    return v / max(float(np.linalg.norm(v)), 1e-6)


def propose(ctx: JobContext, project, take: str, camera: str, n_frames: int, seed: int = 0,
            max_samples: int = 300) -> dict[str, Any]:
    """Generic landmarks on `n_frames` frames spread over a stream's appearance, stored as `auto` annotations."""
    from tracking.annotations import annotate, collect
    from tracking.markup import project_markup
    from tracking.suggest import appearance_frames

    if n_frames < 1:
        raise InputError(f"--frames must be at least 1, got {n_frames}")
    tk, _ = _stream(project, take, camera)
    project.checkpoint()
    index = project_markup(project).detector_index()  # the detector's points in the project's markup order
    done = {f for t, f in collect(project, camera, [take]).items}
    frames, shapes, looks = sample_faces(ctx, project, take, camera, max_samples)
    keep = [i for i, f in enumerate(frames) if f not in done]
    if not keep:
        raise InputError(f"no face found in the sampled frames of {take}/{camera} (or all are annotated)",
                         hint="check the video shows a frontal face; place landmarks by hand instead")
    chosen = [keep[j] for j in appearance_frames(np.stack([looks[i] for i in keep]), n_frames, seed)]
    for i in chosen:
        annotate(project, take, camera, frames[i], shapes[i][index], int(tk.frames), kind="auto")
    return {"take": take, "camera": camera, "sampled_face_frames": len(frames),
            "frames": sorted(frames[i] for i in chosen), "kind": "auto"}


def detect_images(ctx: JobContext, pattern: str, out_dir: str, score: str | None = None) -> dict[str, Any]:
    """Generic 68-point landmarks on image files: one iBUG .pts per image with a face (the largest face),
    the images without one, and with `score` (a glob of truth files) the NME of each scored face."""
    from app.jobs.aam import _glob, read_image
    from tracking.generic_landmarks import GenericLandmarker
    from tracking.markup import write_pts

    images = _glob(pattern, "images")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    marker = GenericLandmarker()
    written, missing, found, by = [], [], {}, {}
    for i, img_path in enumerate(images):
        faces = marker.faces(read_image(img_path))
        if faces:
            dest = out / f"{img_path.stem}.pts"
            write_pts(dest, faces[0].landmarks)
            written.append(str(dest))
            found[img_path] = faces
            by[str(img_path)] = faces[0].detector
        else:
            missing.append(str(img_path))
        ctx.report((i + 1) / len(images), f"detected {img_path.name}")
    counts = {name: sum(v == name for v in by.values()) for name in sorted(set(by.values()))}
    result: dict[str, Any] = {"written": written, "no_face": missing, "images": len(images), "detector": by,
                              "found_by": counts}
    if score:
        result["score"] = score_faces(images, found, score)
    return result


def score_faces(images: list[Path], found: dict[Path, list], pattern: str) -> dict[str, Any]:
    """NME of detected faces against truth files (each truth matched to the detected face nearest it)."""
    from app.jobs.aam import _glob, pair
    from tracking.generic_landmarks import nme
    from tracking.markup import IBUG68, read_landmarks

    rows, missed, skipped = [], 0, []
    for img, lm in pair(images, _glob(pattern, "truth landmark files")):
        truth = read_landmarks(lm)
        if len(truth) != IBUG68.n_points:  # another markup: not comparable point by point
            skipped.append(str(lm))
            continue
        faces = found.get(img, [])
        if not faces:
            missed += 1
            continue
        best = min(faces, key=lambda f: np.linalg.norm(f.landmarks.mean(0) - truth.mean(0)))
        rows.append(float(nme(best.landmarks, truth)))
    e = np.asarray(rows)
    return {"faces": len(rows) + missed, "detected": len(rows), "missed": missed, "not_ibug68": skipped,
            "nme_mean": float(e.mean()) if len(e) else float("nan"),
            "nme_median": float(np.median(e)) if len(e) else float("nan")}


def build_from_project(ctx: JobContext, project, camera: str, takes: list[str] | None = None,
                       exclude_auto: bool = False, **build_args: Any) -> dict[str, Any]:
    """Build and save a camera's AAM from the project's own annotations; a summary."""
    import time

    from tracking.annotations import build_camera_model, collect

    project.config.rig.camera(camera)
    project.checkpoint()
    aset = collect(project, camera, takes, exclude_auto)
    t0 = time.perf_counter()
    ctx.report(0.0, f"building the AAM of {camera} from {len(aset.items)} annotations")
    model, path = build_camera_model(project, camera, takes=takes, exclude_auto=exclude_auto, **build_args)
    kinds = {k: aset.kinds.count(k) for k in sorted(set(aset.kinds))}
    ctx.report(1.0, f"built {path.name}")
    return {"model": str(path), "camera": camera, "images": len(aset.items), "kinds": kinds,
            "shape_modes": int(len(model.shape_var)), "appearance_modes": int(model.levels[0].modes.shape[0]),
            "seconds": time.perf_counter() - t0}


def accept_auto(project, take: str, camera: str, frames: list[int] | None = None) -> dict[str, Any]:
    """Accept auto annotations of a stream as they are (the given frames, or every auto one)."""
    from tracking.annotations import accept, collect

    _stream(project, take, camera)
    project.checkpoint()
    aset = collect(project, camera, [take])
    auto = [f for (_, f), k in zip(aset.items, aset.kinds) if k == "auto"]
    chosen = auto if frames is None else [int(f) for f in frames]
    if missing := sorted(set(chosen) - set(auto)):
        raise InputError(f"frame {missing[0]} of {take}/{camera} has no auto annotation to accept",
                         hint=f"auto annotations are at frames {auto[:12] or 'none'}")
    for f in chosen:
        accept(project, take, camera, f, aset)
    return {"take": take, "camera": camera, "frames": sorted(chosen)}
