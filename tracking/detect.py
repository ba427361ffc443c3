"""Face detection for (re)initialisation and for skipping frames without a face: OpenCV's shipped Haar cascades.

The frontal and profile cascades (profile also on the mirrored image) run on a reduced copy of the frame.
When the caller knows how big the face is (a tracker that just lost it), `detect(image, face_px=...)` reduces
the frame so that face's box spans ~56 px (the cascades' window is 24 px) and scans only box sizes near it,
frontal cascade first and the profile ones only where it found nothing: several times cheaper than a search
over every size, and sizes a seated subject cannot take are skipped anyway.
Boxes are (x, y, w, h) px in the full frame. `shape_from_box` places the model's mean shape in a box using
the box-to-landmarks relation the model learnt when it was built (`calibrate_boxes`).
"""

from __future__ import annotations

import threading

import cv2
import numpy as np

from tracking.aam.features import to_grey
from tracking.aam.model import AAM

SIZED_BOX_PX = 56.0  # box side (px) an expected face is reduced to (fewer hits below ~48 px)
BOX_PER_FACE = 1.25  # Haar box width / landmark-box width, roughly (the exact relation is the model's)


class FaceDetector:
    """Haar-cascade face detector (frontal + profile), nothing downloaded: the cascades ship with OpenCV."""

    name = "haar"

    def __init__(self, min_face_px: int = 40, max_side_px: int = 480, profile: bool = True,
                 min_neighbors: int = 4, scale_factor: float = 1.2) -> None:
        self.frontal = cascade("haarcascade_frontalface_default.xml")
        self.profile = cascade("haarcascade_profileface.xml") if profile else None
        self.min_face_px = min_face_px
        self.max_side_px = max_side_px
        self.min_neighbors = min_neighbors
        self.scale_factor = scale_factor

    def detect(self, image: np.ndarray, face_px: float | None = None,
               spread: tuple[float, float] = (0.6, 1.8), profile: bool = True) -> np.ndarray:
        """Face boxes (k, 4) (x, y, w, h) px, largest first (overlapping boxes merged).

        face_px: the expected width (px) of the face's landmarks; when given, only boxes of about that size
        (`spread` times the box such a face gets) are looked for, on a copy reduced to make them ~56 px.
        profile=False skips the profile cascades this time (a caller that knows the frontal one sees the face).
        """
        grey = to_grey(image)
        if grey.dtype != np.uint8:
            grey = np.clip(grey, 0, 255).astype(np.uint8)
        if face_px is not None and face_px > 0:
            f = min(1.0, SIZED_BOX_PX / (BOX_PER_FACE * face_px))
            lo, hi = (x * BOX_PER_FACE * face_px * f for x in spread)
            sizes = (max(20, int(lo)), max(int(np.ceil(hi)), 21))
        else:
            f = min(1.0, self.max_side_px / max(grey.shape[:2]))
            sizes = (max(12, int(self.min_face_px * f)), 0)
        small = cv2.resize(grey, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else grey
        small = cv2.equalizeHist(small)
        boxes = [self._run(self.frontal, small, sizes)]
        if profile and self.profile is not None and not (face_px and len(boxes[0])):  # sized: if frontal missed
            boxes.append(self._run(self.profile, small, sizes))
            flipped = self._run(self.profile, small[:, ::-1].copy(), sizes)
            if len(flipped):
                flipped[:, 0] = small.shape[1] - flipped[:, 0] - flipped[:, 2]
            boxes.append(flipped)
        allb = np.concatenate([b for b in boxes if len(b)], 0) if any(len(b) for b in boxes) else np.zeros((0, 4))
        return merge_boxes(allb / f)

    def _run(self, cascade: cv2.CascadeClassifier, img: np.ndarray, sizes: tuple[int, int]) -> np.ndarray:
        """One cascade's boxes as a float array (k, 4); sizes = (min, max) box side px (max 0: no limit)."""
        found = cascade.detectMultiScale(img, scaleFactor=self.scale_factor, minNeighbors=self.min_neighbors,
                                         minSize=(sizes[0], sizes[0]), maxSize=(sizes[1], sizes[1]))
        return np.asarray(found, float).reshape(-1, 4)


_LOADED = threading.local()  # cascades parsed once per thread (a classifier is not shared between threads)


def cascade(name: str) -> cv2.CascadeClassifier:
    """One of OpenCV's shipped Haar cascades by file name, parsed once per thread (~10 ms a file)."""
    cache = _LOADED.__dict__.setdefault("cascades", {})
    if name not in cache:
        cache[name] = cv2.CascadeClassifier(cv2.data.haarcascades + name)
    return cache[name]


def merge_boxes(boxes: np.ndarray, iou_min: float = 0.3) -> np.ndarray:
    """Merge overlapping boxes (largest first), averaging each cluster.

    The clusters' leaders are OpenCV's non-maximum suppression of the boxes scored by their area
    (cv2.dnn.NMSBoxes); every other box joins the first leader it overlaps by `iou_min` or more, and each
    cluster is averaged (tests/test_detect.py checks this against the greedy merge it replaced).
    """
    if len(boxes) == 0:
        return np.zeros((0, 4))
    boxes = np.asarray(boxes, float)
    area = boxes[:, 2] * boxes[:, 3]
    keep = np.asarray(cv2.dnn.NMSBoxes(boxes.tolist(), area.tolist(), 0.0, float(iou_min)), int).reshape(-1)
    keep = keep[np.argsort(-area[keep], kind="stable")]
    overlaps = np.stack([iou(boxes[k], boxes) >= iou_min for k in keep])  # (leaders, boxes)
    overlaps[np.arange(len(keep)), keep] = True
    owner = np.argmax(overlaps, axis=0)  # the first leader each box overlaps
    owner[~overlaps.any(0)] = -1
    return np.array([boxes[owner == j].mean(0) for j in range(len(keep))])


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of box a (4,) with boxes b (k, 4) (or one box)."""
    b = np.atleast_2d(b)
    x0 = np.maximum(a[0], b[:, 0])
    y0 = np.maximum(a[1], b[:, 1])
    x1 = np.minimum(a[0] + a[2], b[:, 0] + b[:, 2])
    y1 = np.minimum(a[1] + a[3], b[:, 1] + b[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    return inter / (a[2] * a[3] + b[:, 2] * b[:, 3] - inter + 1e-9)


def landmark_box(shape: np.ndarray) -> np.ndarray:
    """Bounding box (x, y, w, h) of landmarks (n, 2)."""
    lo, hi = np.nanmin(shape, 0), np.nanmax(shape, 0)
    return np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])


def shape_from_box(model: AAM, box: np.ndarray, detector: str = "haar") -> np.ndarray:
    """Initial landmarks (n, 2) px: the mean shape placed in a detector box by the model's box relation.

    detector: whose boxes these are ("haar", or "dlib-hog" where the model learnt that relation too).
    """
    rel = model.parameters.get("box_to_shape", {}).get(detector) if detector != "haar" else None
    dx, dy, s = model.box_to_shape if rel is None else rel
    m = model.mean_shape - (model.mean_shape.min(0) + model.mean_shape.max(0)) / 2
    width = np.ptp(model.mean_shape[:, 0])
    centre = np.array([box[0] + box[2] / 2 + dx * box[2], box[1] + box[3] / 2 + dy * box[2]])
    return m * (s * box[2] / width) + centre


class DlibDetector:
    """dlib's HOG frontal face detector (the optional `dlib` extra), boxes (x, y, w, h) px like FaceDetector's."""

    name = "dlib-hog"

    def __init__(self, upsample: int = 1) -> None:
        self._detector = _dlib_hog()
        self.upsample = upsample

    def detect(self, image: np.ndarray, **_) -> np.ndarray:
        """Face boxes (k, 4) (x, y, w, h) px, largest first."""
        grey = to_grey(image)
        if grey.dtype != np.uint8:
            grey = np.clip(grey, 0, 255).astype(np.uint8)
        rects = self._detector(np.ascontiguousarray(grey), self.upsample)
        boxes = np.array([[r.left(), r.top(), r.width(), r.height()] for r in rects], float).reshape(-1, 4)
        return boxes[np.argsort(-(boxes[:, 2] * boxes[:, 3]))]


_HOG = threading.local()


def _dlib_hog():
    """dlib's HOG face detector, built once per thread (building it takes ~1 s, and a camera's AAM build and its
    tracker each made one; dlib's detectors are not safe to share between threads)."""
    if getattr(_HOG, "detector", None) is None:
        import dlib

        _HOG.detector = dlib.get_frontal_face_detector()
    return _HOG.detector


def initial_detector() -> DlibDetector | FaceDetector:
    """The detector for starting fits from nothing: dlib's HOG one where `import dlib` works, else the cascades."""
    try:
        return DlibDetector()
    except ImportError:
        return FaceDetector(min_face_px=20)


def calibrate_boxes(model: AAM, images, shapes: np.ndarray, detector: FaceDetector | None = None,
                    max_images: int = 100) -> int:
    """Learn the detector-box -> landmarks relation from training images; returns how many faces matched.

    Without a detector: the cascades' relation (model.box_to_shape) and, where dlib imports, dlib's too
    (model.parameters["box_to_shape"]). At most `max_images` evenly spread images are looked at (a median of
    a few hundred boxes is settled; detection is most of a fast build's time otherwise).
    """
    if len(images) > max_images:
        pick = np.linspace(0, len(images) - 1, max_images).round().astype(int)
        images, shapes = [images[i] for i in pick], np.asarray(shapes)[pick]
    if detector is None:
        matched = calibrate_boxes(model, images, shapes, FaceDetector(), max_images)
        init = initial_detector()
        if init.name != "haar":
            calibrate_boxes(model, images, shapes, init, max_images)
        return matched
    rel = _box_relations(detector, images, shapes)
    if len(rel) >= 2:
        if detector.name == "haar":
            model.box_to_shape = np.median(np.array(rel), 0)
        else:
            model.parameters.setdefault("box_to_shape", {})[detector.name] = np.median(np.array(rel), 0).tolist()
    return len(rel)


def _box_relations(detector, images, shapes: np.ndarray) -> list[list[float]]:
    """Per image whose best box overlaps its landmarks: (centre dx, dy, landmark width) over the box width."""
    rel = []
    for img, s in zip(images, shapes, strict=True):
        lb = landmark_box(s)
        boxes = detector.detect(img)
        if len(boxes) == 0:
            continue
        j = int(np.argmax(iou(lb, boxes)))
        b = boxes[j]
        if iou(lb, b)[0] < 0.2:
            continue
        c_l = lb[:2] + lb[2:] / 2
        c_b = b[:2] + b[2:] / 2
        rel.append([(c_l[0] - c_b[0]) / b[2], (c_l[1] - c_b[1]) / b[2], lb[2] / b[2]])
    return rel
