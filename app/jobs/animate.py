"""Render a pose sequence (a `headpose predict` output, or any pose + shape) as the point-model animation.

Reads the motion from an .npz: `rotation` (T x 3 deg: nod, yaw, roll; as `headpose predict` writes it, or
`rotation_deg`) with optional `translation` (T x 3 mm), or `pose` (T x 3 or T x 6), or a corpus
prediction's `pred:<uid>` (and its `truth:<uid>`, drawn beside it). The shape is the average iBUG-68 face
unless a mesh file gives `vertices` (M x 3 or T x M x 3 mm, head frame) and optionally `triangles` (K x 3).
The frame rate is the file's `fps` (a number or text such as '60000/1001'), or the caller's.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from capture.animation import Panel, write_animation
from capture.mean_face import mean_face_68
from geometry.errors import InputError


@dataclass
class Motion:
    """What one animation draws: named pose sequences (T x 6, deg and mm) at a frame rate."""

    panels: dict[str, np.ndarray]
    fps: float | None


def _as_pose(a: np.ndarray, path: Path, key: str) -> np.ndarray:
    """A T x 6 pose (nod, yaw, roll deg; tx, ty, tz mm) from a T x 3 or T x 6 array, checked."""
    a = np.asarray(a, float)
    if a.ndim == 3:                                   # samples x T x D: draw the first sample
        a = a[0]
    if a.ndim != 2 or a.shape[1] not in (3, 6) or len(a) < 1:
        raise InputError(f"'{key}' has shape {a.shape}, not frames x 3 or frames x 6", path=str(path),
                         hint="give rotation_deg (T x 3), pose (T x 6) or a predict output")
    if not np.all(np.isfinite(a)):
        raise InputError(f"'{key}' holds NaN or infinite values", path=str(path),
                         hint="fill or cut the gaps before animating")
    out = np.zeros((len(a), 6))
    out[:, : a.shape[1]] = a
    return out


def _rate(value: np.ndarray, path: Path) -> float:
    """A frame rate stored as a number or as text ('25', '60000/1001'), in frames per second."""
    try:
        v = value.item() if hasattr(value, "item") else value
        rate = float(Fraction(v.decode() if isinstance(v, bytes) else str(v)))
    except (ValueError, ZeroDivisionError):
        raise InputError(f"'fps' is {value!r}, not a frame rate", path=str(path), hint="pass --fps RATE") from None
    return rate


def read_motion(path: str | Path, utterance: str | None = None) -> Motion:
    """The pose sequences to animate from a prediction / pose .npz (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("no such motion file", path=str(path), hint="give a .npz from headpose predict")
    try:
        z = np.load(path, allow_pickle=False)
        keys = list(z.keys())
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        raise InputError(f"not a readable .npz ({e.__class__.__name__})", path=str(path),
                         hint="give a .npz from headpose predict") from None
    fps = _rate(z["fps"], path) if "fps" in keys else None
    rot = next((k for k in ("rotation", "rotation_deg") if k in keys), None)
    if rot is not None:
        pose = _as_pose(z[rot], path, rot)
        tr = next((k for k in ("translation", "translation_mm") if k in keys), None)
        if tr is not None:
            pose[:, 3:] = _as_pose(z[tr], path, tr)[: len(pose), :3]
        return Motion({"prediction": pose}, fps)
    if "pose" in keys:
        return Motion({"pose": _as_pose(z["pose"], path, "pose")}, fps)
    preds = sorted(k[5:] for k in keys if k.startswith("pred:"))
    if not preds:
        raise InputError("holds no rotation_deg, pose or pred:<utterance> array", path=str(path),
                         hint="give a .npz from headpose predict")
    uid = utterance or preds[0]
    if uid not in preds:
        raise InputError(f"has no utterance '{uid}'", path=str(path), hint=f"choose one of {', '.join(preds[:8])}")
    panels = {}
    if f"truth:{uid}" in keys:
        panels["truth"] = _as_pose(z[f"truth:{uid}"], path, f"truth:{uid}")
    panels["prediction"] = _as_pose(z[f"pred:{uid}"], path, f"pred:{uid}")
    return Motion(panels, fps)


def read_mesh(path: str | Path | None) -> tuple[np.ndarray, np.ndarray | None]:
    """(vertices M x 3 or T x M x 3 mm, triangles K x 3 or None); the average iBUG-68 face without a file."""
    if path is None:
        return mean_face_68(), None
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
        verts = np.asarray(z["vertices"] if "vertices" in z else z["shape"], float)
        tris = np.asarray(z["triangles"], int) if "triangles" in z else None
    except Exception as e:  # noqa: BLE001
        raise InputError(f"not a mesh .npz with 'vertices' ({e.__class__.__name__})", path=str(path),
                         hint="save vertices (M x 3 mm) and optionally triangles (K x 3) with numpy.savez") from None
    if verts.ndim not in (2, 3) or verts.shape[-1] != 3 or not np.all(np.isfinite(verts)):
        raise InputError(f"vertices have shape {verts.shape} or non-finite values", path=str(path),
                         hint="vertices must be M x 3 (or frames x M x 3) millimetres")
    if tris is not None and (tris.ndim != 2 or tris.shape[1] != 3 or tris.min() < 0
                             or tris.max() >= verts.shape[-2]):
        raise InputError("triangles do not index the vertices", path=str(path), hint="triangles are K x 3 indices")
    return verts, tris


def animate(motion_path: str | Path, out: str | Path, *, audio: str | Path | None = None,
            mesh: str | Path | None = None, fps: float | Fraction | None = None, utterance: str | None = None,
            size: tuple[int, int] = (360, 400)) -> dict:
    """Write the animation .mp4 (audio muxed when given); returns {path, frames, duration_s, panels}."""
    motion = read_motion(motion_path, utterance)
    rate = fps if fps is not None else motion.fps
    if rate is None or not float(rate) > 0:
        raise InputError("the motion file carries no frame rate", path=str(motion_path), hint="pass --fps RATE")
    verts, tris = read_mesh(mesh)
    reference = verts if verts.ndim == 2 else verts.mean(axis=0)
    colours = {"truth": (40, 140, 40), "prediction": (200, 80, 30), "pose": (200, 80, 30)}
    panels = [Panel(name, pose, verts, colours.get(name, (60, 60, 60))) for name, pose in motion.panels.items()]
    samples, rate_hz = None, 16000
    if audio is not None:
        from capture.media import read_audio

        samples, rate_hz = read_audio(audio)
    info = write_animation(out, panels, reference, audio=samples, audio_rate_hz=rate_hz, fps=float(rate),
                           size=size, triangles=tris)
    return {**info, "panels": list(motion.panels)}
