"""Generic 68-point face landmarks from models that ship inside PyPI wheels (optional extra `landmarks`).

dlib's frontal-face HOG detector (in the `dlib-bin` wheel) finds faces, and where it finds none, dlib's CNN
face detector (the MMOD model of the same `face-recognition-models` wheel: slower, but it finds turned, dark
and small faces the HOG misses); the 68-point shape predictor of that wheel places the landmarks. Each face
says which detector found it. Nothing is downloaded at run time. That predictor was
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
CNN_FILE = "mmod_human_face_detector.dat"
CNN_TO_HOG_SIDE = 1.0  # HOG box side / CNN box side (not calibrated yet: the CNN box is used as it is)
CNN_TO_HOG_DY = 0.0  # HOG box centre below the CNN one, in HOG box sides (likewise)
# dlib 68-point index -> iBUG 68 index (dlib's predictor was trained on iBUG 300-W: the identity).
DLIB68_TO_IBUG68 = np.arange(IBUG68.n_points)


@dataclass
class Face:
    """One detected face: its box (x, y, w, h) px, the detector's score and 68 iBUG landmarks (68, 2) px."""

    box: np.ndarray
    score: float
    landmarks: np.ndarray
    detector: str = "dlib-hog"  # which detector found it: "dlib-hog" or "dlib-cnn"


def available() -> bool:
    """Whether the optional `landmarks` extra is installed (dlib and the predictor file are found)."""
    try:
        predictor_path()
        import dlib  # noqa: F401
    except (InputError, ImportError):
        return False
    return True


def predictor_path(name: str = PREDICTOR_FILE) -> Path:
    """A model file inside the face_recognition_models wheel (found without importing it)."""
    spec = importlib.util.find_spec("face_recognition_models")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / "models" / name
        if path.is_file():
            return path
    raise InputError("generic face landmarks need the face-recognition-models package", hint=INSTALL_HINT)


class GenericLandmarker:
    """dlib HOG face detector + 68-point shape predictor; thread-safe (one lock around dlib)."""

    def __init__(self, upsample: int = 1, cnn: bool = True, cnn_max_side_px: int = 640) -> None:
        """cnn: fall back to the CNN detector where the HOG one finds nothing (on a copy at most
        cnn_max_side_px on its longer side: the CNN's cost grows with the pixels)."""
        try:
            import dlib
        except ImportError:
            raise InputError("generic face landmarks need dlib", hint=INSTALL_HINT) from None
        self._detector = dlib.get_frontal_face_detector()
        self._predictor = dlib.shape_predictor(str(predictor_path()))
        self._cnn_path = predictor_path(CNN_FILE) if cnn else None
        self._cnn = None  # loaded on first use
        self.cnn_max_side_px = int(cnn_max_side_px)
        self._dlib = dlib
        self.upsample = int(upsample)
        self._lock = threading.Lock()

    def faces(self, image: np.ndarray) -> list[Face]:
        """Every face in an image (BGR or grey uint8), largest first, with its 68 iBUG landmarks (0-based px):
        the HOG detector's, or where it finds none the CNN detector's (Face.detector says which)."""
        grey = _grey(image)
        with self._lock:
            rects, scores, _ = self._detector.run(grey, self.upsample, 0.0)
            found = [(r, float(sc), "dlib-hog") for r, sc in zip(rects, scores)]
            if not found and self._cnn_path is not None:
                found = self._cnn_faces(grey)
            shapes = [self._predictor(grey, r) for r, _, _ in found]
        out = []
        for (r, sc, name), sh in zip(found, shapes):
            pts = np.array([[p.x, p.y] for p in sh.parts()], float)[DLIB68_TO_IBUG68]
            out.append(Face(np.array([r.left(), r.top(), r.width(), r.height()], float), sc, pts, name))
        return sorted(out, key=lambda f: -f.box[2] * f.box[3])

    def _cnn_faces(self, grey: np.ndarray) -> list:
        """The CNN detector's faces as (HOG-sized dlib rectangle, confidence, "dlib-cnn"), full-image px.

        The box may be mapped towards the HOG boxes the predictor was trained on (CNN_TO_HOG_SIDE, _DY: the
        identity until that relation is measured).
        """
        import cv2

        if self._cnn is None:
            self._cnn = self._dlib.cnn_face_detection_model_v1(str(self._cnn_path))
        f = min(1.0, self.cnn_max_side_px / max(grey.shape[:2]))
        small = cv2.resize(grey, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else grey
        rgb = np.ascontiguousarray(np.repeat(small[..., None], 3, axis=2))
        out = []
        for d in self._cnn(rgb, 0):  # no upsampling: the copy is already at the size the CNN handles well
            r = d.rect
            cx, cy = (r.left() + r.right()) / 2 / f, (r.top() + r.bottom()) / 2 / f
            side = (r.right() - r.left()) / f * CNN_TO_HOG_SIDE
            cy += CNN_TO_HOG_DY * side
            out.append((self._dlib.rectangle(int(round(cx - side / 2)), int(round(cy - side / 2)),
                                             int(round(cx + side / 2)), int(round(cy + side / 2))),
                        float(d.confidence), "dlib-cnn"))
        return out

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
