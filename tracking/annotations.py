"""Annotation sets: the hand-labelled frames of one camera that its AAM is built from, and the retrain loop.

Annotated and corrected frames live in the store like any other landmarks (status annotated/corrected,
written through the journal), so a set is simply every fully labelled edited frame of a camera across takes;
`/annotations/<camera>` lists them with their take and frame for provenance. `build_camera_model` reads
their images, builds the AAM, learns the detector-box relation and saves it to models/aam/<camera>.h5.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture.store import STATUS
from geometry.errors import InputError
from tracking.markup import IBUG68, Markup

EDITED = (STATUS["annotated"], STATUS["corrected"])


@dataclass
class AnnotationSet:
    """Labelled frames of one camera: (take, frame) pairs and their landmarks (N, n, 2) px."""

    camera: str
    items: list[tuple[str, int]]
    landmarks: np.ndarray


def model_path(project, camera: str) -> Path:
    """Where a camera's AAM is kept."""
    return project.root / "models" / "aam" / f"{camera}.h5"


def annotate(project, take: str, camera: str, frame: int, landmarks: np.ndarray, n_frames: int,
             source: str = "annotated") -> int:
    """Record a hand annotation of all points of one frame through the journal (durable); returns its seq."""
    pts = np.asarray(landmarks, float)
    if not np.isfinite(pts).all():
        raise InputError(f"annotation of {take}/{camera} frame {frame} has NaN points",
                         hint="place every landmark before adding the frame to the training set")
    return project.journal.append("set_points", take=take, camera=camera, frame=int(frame),
                                  points=list(range(len(pts))), xy=pts.tolist(), n_points=len(pts),
                                  frames=int(n_frames), source=source)


def collect(project, camera: str, takes: list[str] | None = None) -> AnnotationSet:
    """Every fully labelled annotated/corrected frame of a camera in the store."""
    items, shapes = [], []
    for take in takes or sorted(project.config.takes):
        g = f"takes/{take}/{camera}"
        status = project.store.array(f"{g}/status")
        if status is None:
            continue
        lm = project.store.array(f"{g}/landmarks")
        for i in np.flatnonzero(np.isin(status, EDITED)):
            if np.isfinite(lm[i]).all():
                items.append((take, int(i)))
                shapes.append(lm[i])
    n = shapes[0].shape[0] if shapes else IBUG68.n_points
    return AnnotationSet(camera, items, np.array(shapes, float).reshape(-1, n, 2))


def build_camera_model(project, camera: str, markup: Markup = IBUG68, **build_args):
    """Build, calibrate and save a camera's AAM from its annotation set; returns (model, path)."""
    from capture.media import VideoReader
    from tracking.aam import model_io
    from tracking.aam.build import build
    from tracking.detect import calibrate_boxes

    aset = collect(project, camera)
    if len(aset.items) < 2:
        raise InputError(f"camera {camera} has {len(aset.items)} annotated frames; an AAM needs at least 2",
                         hint="annotate a handful of frames at extreme poses first")
    images, names = [], []
    readers: dict[str, VideoReader] = {}
    try:
        for take, frame in aset.items:
            if take not in readers:
                readers[take] = VideoReader(project.resolve(project.take(take).cameras[camera].path))
            images.append(readers[take].frame(frame))
            names.append(f"{take}/{camera} frame {frame}")
    finally:
        for r in readers.values():
            r.close()
    model = build(images, aset.landmarks, markup=markup, names=names,
                  provenance={"camera": camera, "frames": [list(x) for x in aset.items]}, **build_args)
    calibrate_boxes(model, images, aset.landmarks)
    path = model_path(project, camera)
    model_io.save(model, path)
    with project.store.transaction() as f:
        key = f"annotations/{camera}"
        if key in f:
            del f[key]
        g = f.require_group(key)
        g.create_dataset("takes", data=np.array([t for t, _ in aset.items], dtype="S"))
        g.create_dataset("frames", data=np.array([i for _, i in aset.items], np.int64))
        g.attrs["model"] = project.relative(path)
    return model, path
