"""Generic 68-point face landmarks from models that ship inside PyPI wheels (optional extra `landmarks`).

dlib's frontal-face HOG detector (in the `dlib-bin` wheel) finds faces; the 68-point shape predictor of the
`face-recognition-models` wheel places the landmarks. Nothing is downloaded at run time. That predictor was
trained on iBUG 300-W, so its 68 points *are* the iBUG 68 markup, in the same order; `DLIB68_TO_IBUG68` makes
the mapping explicit (the identity) and is applied anyway, so a different predictor only needs a new table.
Licences (see docs/landmarks.md): dlib is Boost Software License 1.0; the 68-point model was trained on 300-W,
whose images and annotations are licensed for research only, so the model should not be used commercially.

face_recognition_models cannot be imported here (it imports the removed pkg_resources), so its model files are
located through its import spec without importing it.
"""

from __future__ import annotations

import importlib.util
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry.errors import InputError
from tracking.markup import IBUG68

INSTALL_HINT = "install the optional extra: pip install 'headpose-workstation[landmarks]' (dlib-bin, " \
               "face-recognition-models)"
PREDICTOR_FILE = "shape_predictor_68_face_landmarks.dat"
# dlib 68-point index -> iBUG 68 index (dlib's predictor was trained on iBUG 300-W: the identity).
DLIB68_TO_IBUG68 = np.arange(IBUG68.n_points)


@dataclass
class Face:
    """One detected face: its box (x, y, w, h) px, the detector's score and 68 iBUG landmarks (68, 2) px."""

    box: np.ndarray
    score: float
    landmarks: np.ndarray


def available() -> bool:
    """Whether the optional `landmarks` extra is installed (dlib and the predictor file are found)."""
    try:
        predictor_path()
        import dlib  # noqa: F401
    except (InputError, ImportError):
        return False
    return True


def predictor_path() -> Path:
    """The 68-point predictor file inside the face_recognition_models wheel (found without importing it)."""
    spec = importlib.util.find_spec("face_recognition_models")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / "models" / PREDICTOR_FILE
        if path.is_file():
            return path
    raise InputError("generic face landmarks need the face-recognition-models package", hint=INSTALL_HINT)


class GenericLandmarker:
    """dlib HOG face detector + 68-point shape predictor; thread-safe (one lock around dlib)."""

    def __init__(self, upsample: int = 1) -> None:
        try:
            import dlib
        except ImportError:
            raise InputError("generic face landmarks need dlib", hint=INSTALL_HINT) from None
        self._detector = dlib.get_frontal_face_detector()
        self._predictor = dlib.shape_predictor(str(predictor_path()))
        self._dlib = dlib
        self.upsample = int(upsample)
        self._lock = threading.Lock()

    def faces(self, image: np.ndarray) -> list[Face]:
        """Every face in an image (BGR or grey uint8), largest first, with its 68 iBUG landmarks (0-based px)."""
        grey = _grey(image)
        with self._lock:
            rects, scores, _ = self._detector.run(grey, self.upsample, 0.0)
            shapes = [self._predictor(grey, r) for r in rects]
        out = []
        for r, sc, sh in zip(rects, scores, shapes):
            pts = np.array([[p.x, p.y] for p in sh.parts()], float)[DLIB68_TO_IBUG68]
            out.append(Face(np.array([r.left(), r.top(), r.width(), r.height()], float), float(sc), pts))
        return sorted(out, key=lambda f: -f.box[2] * f.box[3])

    def landmarks(self, image: np.ndarray) -> np.ndarray | None:
        """The largest face's 68 iBUG landmarks (68, 2) px, or None when no face is found."""
        found = self.faces(image)
        return found[0].landmarks if found else None

    def refine(self, image: np.ndarray, box: np.ndarray) -> np.ndarray:
        """68 landmarks predicted inside a given face box (x, y, w, h) px, without running the detector."""
        x, y, w, h = (int(round(v)) for v in box)
        rect = self._dlib.rectangle(x, y, x + w, y + h)
        with self._lock:
            sh = self._predictor(_grey(image), rect)
        return np.array([[p.x, p.y] for p in sh.parts()], float)[DLIB68_TO_IBUG68]


def _grey(image: np.ndarray) -> np.ndarray:
    """A contiguous uint8 grey copy of a BGR / grey image (what dlib's HOG detector reads)."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def nme(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Mean point error over the outer-eye-corner distance of the truth (...,), iBUG 68 points."""
    err = np.linalg.norm(np.asarray(predicted, float) - np.asarray(truth, float), axis=-1).mean(-1)
    return err / IBUG68.interocular_px(truth)
