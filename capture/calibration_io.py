"""Calibration files other tools read: OpenCV FileStorage YAML per camera and aniposelib's calibration.toml.

YAML (one camera per file, the keys OpenCV's calibration sample writes): image_width, image_height,
camera_matrix, distortion_coefficients, plus R (3x3, world -> camera), T (3x1, mm) and
avg_reprojection_error. TOML (aniposelib CameraGroup.dump): one [cam_N] table per camera with name,
size [w, h], matrix, distortions, rotation (Rodrigues, world -> camera), translation (mm), and a
[metadata] table. Readers raise InputError naming the file on anything malformed.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from geometry.camera import Camera
from geometry.errors import InputError
from geometry.rotations import matrix_to_rodrigues, rodrigues_to_matrix


def write_yaml(path: str | os.PathLike, camera: Camera, *, rms_px: float | None = None,
               board: tuple[int, int, float] | None = None) -> Path:
    """Write one camera as OpenCV FileStorage YAML."""
    path = Path(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise InputError("cannot write the calibration file", path=path, hint="check the folder exists "
                         "and is writable")
    try:
        fs.write("camera_name", camera.name)
        fs.write("image_width", int(camera.width))
        fs.write("image_height", int(camera.height))
        if board is not None:
            fs.write("board_width", int(board[0]))
            fs.write("board_height", int(board[1]))
            fs.write("square_size", float(board[2]))
        fs.write("camera_matrix", np.asarray(camera.K, float))
        fs.write("distortion_coefficients", np.asarray(camera.dist, float).reshape(5, 1))
        fs.write("R", np.asarray(camera.R, float))
        fs.write("T", np.asarray(camera.t, float).reshape(3, 1))
        if rms_px is not None:
            fs.write("avg_reprojection_error", float(rms_px))
    finally:
        fs.release()
    return path


def read_yaml(path: str | os.PathLike, name: str | None = None) -> Camera:
    """Read one camera from OpenCV FileStorage YAML/XML (R, T optional: identity / zero)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("calibration file not found", path=path)
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error:
        fs = None
    if fs is None or not fs.isOpened():
        raise InputError("not an OpenCV FileStorage file (YAML/XML)", path=path)
    try:
        K = _mat(fs, ("camera_matrix", "K", "M", "cameraMatrix"))
        if K is None or K.shape != (3, 3):
            raise InputError("no 3x3 camera_matrix in the file", path=path,
                             hint="expected OpenCV calibration output (camera_matrix, distortion_coefficients)")
        D = _mat(fs, ("distortion_coefficients", "D", "dist", "distCoeffs"))
        R = _mat(fs, ("R", "rotation"))
        T = _mat(fs, ("T", "translation"))
        w = _int(fs, "image_width")
        h = _int(fs, "image_height")
        cam_name = fs.getNode("camera_name").string() if not fs.getNode("camera_name").empty() else ""
    finally:
        fs.release()
    if R is not None and R.size == 3:
        R = rodrigues_to_matrix(R.ravel())
    return Camera(name or cam_name or path.stem, K, np.zeros(5) if D is None else D.ravel()[:5],
                  np.eye(3) if R is None else R.reshape(3, 3), np.zeros(3) if T is None else T.ravel()[:3],
                  w, h)


def _mat(fs: cv2.FileStorage, keys: tuple[str, ...]) -> np.ndarray | None:
    """The first present matrix among `keys`."""
    for k in keys:
        node = fs.getNode(k)
        if not node.empty():
            m = node.mat()
            if m is not None:
                return np.asarray(m, float)
    return None


def _int(fs: cv2.FileStorage, key: str) -> int:
    """An integer node (0 when absent)."""
    node = fs.getNode(key)
    return 0 if node.empty() else int(node.real())


def write_yaml_set(path: str | os.PathLike, cameras: dict[str, Camera], rms_px: dict[str, float] | None = None,
                   board: tuple[int, int, float] | None = None) -> list[Path]:
    """One YAML per camera: `path` itself for one camera, else `<stem>-<camera><suffix>` beside it."""
    path = Path(path)
    if len(cameras) == 1:
        (name, cam), = cameras.items()
        return [write_yaml(path, cam, rms_px=(rms_px or {}).get(name), board=board)]
    return [write_yaml(path.with_name(f"{path.stem}-{n}{path.suffix}"), c, rms_px=(rms_px or {}).get(n),
                       board=board) for n, c in cameras.items()]


def write_toml(path: str | os.PathLike, cameras: dict[str, Camera], *, error_px: float | None = None) -> Path:
    """Write the rig as an aniposelib-compatible calibration.toml."""
    path = Path(path)
    doc: dict = {}
    for i, (name, cam) in enumerate(cameras.items()):
        doc[f"cam_{i}"] = {
            "name": name, "size": [int(cam.width), int(cam.height)], "matrix": cam.K.tolist(),
            "distortions": cam.dist.tolist(), "rotation": matrix_to_rodrigues(cam.R).tolist(),
            "translation": cam.t.tolist(),
        }
    doc["metadata"] = {"adjusted": False, "error": float(error_px if error_px is not None else 0.0),
                       "units": "mm"}
    try:
        with open(path, "wb") as fh:
            tomli_w.dump(doc, fh)
    except OSError as e:
        raise InputError(f"cannot write the calibration file ({e.strerror})", path=path) from None
    return path


def read_toml(path: str | os.PathLike) -> dict[str, Camera]:
    """Read an aniposelib calibration.toml into {name: Camera}."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("calibration file not found", path=path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"calibration.toml does not parse: {e}", path=path) from None
    out = {}
    for key in sorted((k for k in doc if k.startswith("cam_")), key=lambda k: int(k[4:]) if k[4:].isdigit() else 0):
        c = doc[key]
        try:
            name = str(c.get("name", key))
            w, h = (int(v) for v in c.get("size", [0, 0]))
            out[name] = Camera(name, np.array(c["matrix"], float), np.array(c.get("distortions", [0] * 5), float),
                               rodrigues_to_matrix(np.array(c.get("rotation", [0, 0, 0]), float)),
                               np.array(c.get("translation", [0, 0, 0]), float), w, h)
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"camera table [{key}] is invalid ({e})", path=path,
                             hint="each [cam_N] needs name, size, matrix, distortions, rotation, translation") \
                from None
    if not out:
        raise InputError("no [cam_N] tables in the file", path=path, hint="expected an aniposelib calibration.toml")
    return out


def write_any(path: str | os.PathLike, cameras: dict[str, Camera], rms_px: dict[str, float] | None = None,
              board: tuple[int, int, float] | None = None) -> list[Path]:
    """Write .toml (whole rig) or .yaml/.yml/.xml (per camera) by the file's suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        rms = [v for v in (rms_px or {}).values() if np.isfinite(v)]
        return [write_toml(path, cameras, error_px=float(np.sqrt(np.mean(np.square(rms)))) if rms else None)]
    if suffix in (".yaml", ".yml", ".xml"):
        return write_yaml_set(path, cameras, rms_px, board)
    raise InputError(f"unknown calibration file type {suffix!r}", path=path, hint="use .yaml, .yml, .xml or .toml")


def read_any(path: str | os.PathLike) -> dict[str, Camera]:
    """Read .toml (whole rig) or a YAML/XML camera file into {name: Camera}."""
    path = Path(path)
    if path.suffix.lower() == ".toml":
        return read_toml(path)
    cam = read_yaml(path)
    return {cam.name: cam}
