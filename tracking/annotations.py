"""Annotation sets: the hand-labelled frames of one camera that its AAM is built from, and the retrain loop.

A frame joins a camera's set when a wrangler adds it (journal kind `add_annotation`, kept at
`/annotations/<camera>` as "take:frame" keys with their landmarks, frames on the take clock); its landmarks
are also written to the stream with status annotated. `build_camera_model` reads their images, builds the
AAM, learns the detector-box relation and saves it to models/aam/<camera>.h5.

Each annotation has a kind: `manual` (placed by hand or imported), `auto` (proposed by the generic landmark
model, not yet reviewed), `accepted` (an auto one a wrangler approved as it is) or `corrected` (an auto one a
wrangler moved; its stream frame has status corrected, so re-tracking keeps it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from capture.edits import read_annotation_kinds, read_annotations
from capture.store import STATUS
from geometry.errors import InputError
from tracking.markup import IBUG68, Markup, markup_for

EDITED = (STATUS["annotated"], STATUS["corrected"])
KINDS = ("manual", "auto", "accepted", "corrected")


@dataclass
class AnnotationSet:
    """Labelled frames of one camera: (take, frame) pairs and their landmarks (N, n, 2) px."""

    camera: str
    items: list[tuple[str, int]]
    landmarks: np.ndarray
    kinds: list[str] = field(default_factory=list)


def model_path(project, camera: str) -> Path:
    """Where a camera's AAM is kept."""
    return project.root / "models" / "aam" / f"{camera}.h5"


def annotate(project, take: str, camera: str, frame: int, landmarks: np.ndarray, n_frames: int,
             source: str = "annotated", kind: str = "manual") -> int:
    """Label all points of one take-clock frame and add it to the camera's training set (journalled)."""
    if kind not in KINDS:
        raise InputError(f"unknown annotation kind {kind!r}", hint=f"use one of {', '.join(KINDS)}")
    pts = np.asarray(landmarks, float)
    if not np.isfinite(pts).all():
        raise InputError(f"annotation of {take}/{camera} frame {frame} has NaN points",
                         hint="place every landmark before adding the frame to the training set")
    project.journal.append("set_points", take=take, camera=camera, frame=int(frame),
                           points=list(range(len(pts))), xy=pts.tolist(), n_points=len(pts),
                           frames=int(n_frames), source=source)
    return project.journal.append("add_annotation", take=take, camera=camera, frame=int(frame), xy=pts.tolist(),
                                  kind=kind)


def accept(project, take: str, camera: str, frame: int, aset: AnnotationSet | None = None) -> int:
    """Approve an auto annotation as it is (kind accepted); refuses frames that are not annotated.
    `aset`: the stream's current set, when the caller has it (else the journal is applied and it is read)."""
    if aset is None:
        project.checkpoint()
        aset = collect(project, camera, [take])
    if (take, int(frame)) not in aset.items:
        raise InputError(f"frame {frame} of {take}/{camera} is not annotated", hint="propose or place it first")
    pts = aset.landmarks[aset.items.index((take, int(frame)))]
    return project.journal.append("add_annotation", take=take, camera=camera, frame=int(frame), xy=pts.tolist(),
                                  kind="accepted")


def correct(project, take: str, camera: str, frame: int, landmarks: np.ndarray, n_frames: int) -> int:
    """Replace an annotation's points by a wrangler's (stream status corrected, kind corrected)."""
    return annotate(project, take, camera, frame, landmarks, n_frames, source="corrected", kind="corrected")


def collect(project, camera: str, takes: list[str] | None = None, exclude_auto: bool = False) -> AnnotationSet:
    """A camera's training set from /annotations/<camera> (take-clock frames), optionally of some takes only
    and without the unreviewed auto annotations."""
    with project.store.read() as f:
        keys, shapes = read_annotations(f, camera)
        kinds = read_annotation_kinds(f, camera)
    items = [(k.split(":")[0], int(k.split(":")[1])) for k in keys]
    keep = [i for i, (t, _) in enumerate(items) if (takes is None or t in takes)
            and not (exclude_auto and kinds[i] == "auto")]
    n = shapes.shape[1] if len(keys) else IBUG68.n_points
    return AnnotationSet(camera, [items[i] for i in keep], np.asarray(shapes, float).reshape(-1, n, 2)[keep],
                         [kinds[i] for i in keep])


def load_images(project, camera: str, items: list[tuple[str, int]]) -> list[np.ndarray]:
    """The BGR frames of (take, take-clock frame) items of one camera, read from each take's video."""
    from capture.media import VideoReader

    images = []
    readers: dict[str, VideoReader] = {}
    try:
        for take, frame in items:
            ref = project.take(take).cameras[camera]
            if take not in readers:
                readers[take] = VideoReader(project.resolve(ref.path))
            local = frame - int(ref.offset_frames)
            if not 0 <= local < len(readers[take]):
                raise InputError(f"annotated frame {frame} of {take}/{camera} is outside its video",
                                 hint="remove it from the training set")
            images.append(readers[take].frame(local))
    finally:
        for r in readers.values():
            r.close()
    return images


def build_camera_model(project, camera: str, markup: Markup | None = None, items: list[int] | None = None,
                       takes: list[str] | None = None, exclude_auto: bool = False, **build_args):
    """Build, calibrate and save a camera's AAM from its training set (or the subset `items`); (model, path)."""
    from tracking.aam import model_io

    model = build_model(project, camera, markup, items, takes, exclude_auto, **build_args)
    path = model_path(project, camera)
    model_io.save(model, path)
    return model, path


def build_model(project, camera: str, markup: Markup | None = None, items: list[int] | None = None,
                takes: list[str] | None = None, exclude_auto: bool = False, **build_args):
    """An AAM (not saved) from a camera's training set (of some takes, without auto ones), or entries `items`;
    markup None: the project's (markup.toml, else inferred from the set, else iBUG 68)."""
    from tracking.aam.build import build
    from tracking.detect import calibrate_boxes

    aset = collect(project, camera, takes, exclude_auto)
    chosen = list(range(len(aset.items))) if items is None else list(items)
    if len(chosen) < 2:
        raise InputError(f"camera {camera} has {len(chosen)} annotated frames; an AAM needs at least 2",
                         hint="annotate a handful of frames at extreme poses first")
    pairs = [aset.items[i] for i in chosen]
    shapes = aset.landmarks[chosen]
    markup = markup or markup_for(project, shapes.shape[1])
    images = load_images(project, camera, pairs)
    names = [f"{t}/{camera} frame {f}" for t, f in pairs]
    model = build(images, shapes, markup=markup, names=names,
                  provenance={"camera": camera, "frames": [list(x) for x in pairs]}, **build_args)
    calibrate_boxes(model, images, shapes)
    return model
