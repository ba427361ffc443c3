"""Landmark markup schemes (iBUG 68 points) and readers/writers for iBUG .pts and menpo .ljson files.

All landmarks in this package are (x, y) pixel coordinates with the origin at the centre of the top-left
pixel (0-based). iBUG .pts files are 1-based, so one pixel is subtracted on reading and added on writing;
menpo .ljson files store 0-based (y, x) points (menpo's axis order), which are swapped on reading.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geometry.errors import InputError


@dataclass(frozen=True)
class Markup:
    """A landmark scheme: name, point count, named point groups and the two outer eye corners."""

    name: str
    n_points: int
    groups: dict[str, tuple[int, int]] = field(default_factory=dict)  # name -> [start, stop)
    outer_eye_corners: tuple[int, int] | None = None

    def check(self, points: np.ndarray, path: str | os.PathLike | None = None) -> np.ndarray:
        """Validate landmarks (..., n_points, 2) against this scheme; a clear InputError otherwise."""
        pts = np.asarray(points, float)
        if pts.ndim < 2 or pts.shape[-1] != 2 or pts.shape[-2] != self.n_points:
            n = pts.shape[-2] if pts.ndim >= 2 else pts.size
            raise InputError(f"landmarks have {n} points but the {self.name} markup has {self.n_points}",
                             path=path, hint=f"use landmarks annotated with the {self.name} scheme "
                                             "or build a model for this markup")
        return pts

    def interocular_px(self, points: np.ndarray) -> np.ndarray:
        """Distance between the outer eye corners (...,) px: the usual normaliser of landmark error."""
        if self.outer_eye_corners is None:
            p = np.asarray(points, float)
            span = np.nanmax(p, axis=-2) - np.nanmin(p, axis=-2)
            return np.sqrt((span ** 2).sum(-1))
        a, b = self.outer_eye_corners
        p = np.asarray(points, float)
        return np.linalg.norm(p[..., a, :] - p[..., b, :], axis=-1)

    def to_dict(self) -> dict:
        """JSON-ready description (stored with every model)."""
        return {"name": self.name, "n_points": self.n_points,
                "groups": {k: list(v) for k, v in self.groups.items()},
                "outer_eye_corners": list(self.outer_eye_corners) if self.outer_eye_corners else None}

    @classmethod
    def from_dict(cls, d: dict) -> Markup:
        """Inverse of to_dict."""
        eyes = d.get("outer_eye_corners")
        return cls(d["name"], int(d["n_points"]), {k: tuple(v) for k, v in d.get("groups", {}).items()},
                   tuple(eyes) if eyes else None)


IBUG68 = Markup("ibug68", 68, {
    "jaw": (0, 17), "right_eyebrow": (17, 22), "left_eyebrow": (22, 27), "nose_bridge": (27, 31),
    "nostrils": (31, 36), "right_eye": (36, 42), "left_eye": (42, 48), "outer_lip": (48, 60),
    "inner_lip": (60, 68)}, outer_eye_corners=(36, 45))

SCHEMES = {IBUG68.name: IBUG68}


def scheme_for(n_points: int) -> Markup:
    """The known scheme with this many points, else a generic one (no eye corners)."""
    for m in SCHEMES.values():
        if m.n_points == n_points:
            return m
    return Markup(f"generic{n_points}", n_points)


def read_pts(path: str | os.PathLike) -> np.ndarray:
    """Read an iBUG .pts file -> (n, 2) float (x, y) 0-based px."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"cannot read landmark file ({e.strerror})", path=path) from None
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    n_declared = None
    body: list[str] = []
    inside = False
    for ln in lines:
        if ln.lower().startswith("n_points"):
            try:
                n_declared = int(ln.split(":", 1)[1])
            except (IndexError, ValueError):
                raise InputError(f"bad n_points line {ln!r}", path=path) from None
        elif ln.startswith("{"):
            inside = True
        elif ln.startswith("}"):
            inside = False
        elif inside:
            body.append(ln)
    try:
        pts = np.array([[float(v) for v in ln.split()[:2]] for ln in body], float).reshape(-1, 2)
    except ValueError:
        raise InputError("a point line is not two numbers", path=path,
                         hint="expected 'version: 1', 'n_points: N', '{', N lines 'x y', '}'") from None
    if n_declared is None or len(pts) != n_declared or len(pts) == 0:
        raise InputError(f"declares {n_declared} points but holds {len(pts)}", path=path,
                         hint="the file is truncated or not an iBUG .pts file")
    return pts - 1.0


def write_pts(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write (n, 2) 0-based (x, y) px as an iBUG .pts file (1-based)."""
    pts = np.asarray(points, float) + 1.0
    lines = ["version: 1", f"n_points: {len(pts)}", "{", *[f"{x:.3f} {y:.3f}" for x, y in pts], "}"]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_ljson(path: str | os.PathLike) -> np.ndarray:
    """Read a menpo .ljson landmark file (versions 1-3) -> (n, 2) float (x, y) 0-based px; null -> NaN."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise InputError(f"not a readable .ljson file ({e})", path=path) from None
    try:
        if "groups" in d and isinstance(d["groups"], list):  # v1: groups of {"point": [y, x]}
            yx = [lm["point"] for g in d["groups"] for lm in g["landmarks"]]
        elif "groups" in d:  # v3: {"groups": {label: {"landmarks": {"points": ...}}}}
            first = next(iter(d["groups"].values()))
            yx = first["landmarks"]["points"]
        else:  # v2
            yx = d["landmarks"]["points"]
        arr = np.array([[np.nan if v is None else float(v) for v in p[:2]] for p in yx], float).reshape(-1, 2)
    except (KeyError, TypeError, StopIteration, ValueError):
        raise InputError("no landmark points found in the .ljson file", path=path,
                         hint="expected menpo's landmark JSON (landmarks.points)") from None
    if len(arr) == 0:
        raise InputError("the .ljson file holds no points", path=path)
    return arr[:, ::-1].copy()


def read_landmarks(path: str | os.PathLike) -> np.ndarray:
    """Read a landmark file by extension (.pts or .ljson) -> (n, 2) (x, y) 0-based px."""
    suffix = Path(path).suffix.lower()
    if suffix == ".pts":
        return read_pts(path)
    if suffix == ".ljson":
        return read_ljson(path)
    raise InputError(f"unknown landmark file type {suffix!r}", path=path, hint="use iBUG .pts or menpo .ljson")
