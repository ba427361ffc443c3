"""Landmark markups as data (iBUG 68 built in, others from a project's markup.toml) and landmark files.

Readers/writers for iBUG .pts and menpo .ljson files follow.

All landmarks in this package are (x, y) pixel coordinates with the origin at the centre of the top-left
pixel (0-based). iBUG .pts files are 1-based, so one pixel is subtracted on reading and added on writing;
menpo .ljson files store 0-based (y, x) points (menpo's axis order), which are swapped on reading.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geometry.errors import InputError
from geometry.pose import IBUG68_STABLE

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Markup:
    """A landmark scheme as data: point count, names, drawing groups, mirror pairs, triangles, stable-point
    candidates for pose, the outer eye corners and how the generic detector's points map onto it."""

    name: str
    n_points: int
    groups: dict[str, tuple[int, int]] = field(default_factory=dict)  # name -> [start, stop)
    outer_eye_corners: tuple[int, int] | None = None
    point_names: tuple[str, ...] = ()
    mirror_pairs: tuple[tuple[int, int], ...] = ()
    triangles: tuple[tuple[int, int, int], ...] = ()  # empty: Delaunay of the mean shape (see mesh)
    stable_points: tuple[int, ...] = ()  # empty: chosen from the data (geometry.pose.choose_stable_points)
    detector_points: tuple[int, ...] | None = None  # per point the generic detector's index (-1: none)

    def check(self, points: np.ndarray, path: str | os.PathLike | None = None) -> np.ndarray:
        """Validate landmarks (..., n_points, 2) against this scheme; a clear InputError otherwise."""
        pts = np.asarray(points, float)
        if pts.ndim < 2 or pts.shape[-1] != 2 or pts.shape[-2] != self.n_points:
            n = pts.shape[-2] if pts.ndim >= 2 else pts.size
            raise InputError(f"landmarks have {n} points but the {self.name} markup has {self.n_points}",
                             path=path, hint=f"use landmarks annotated with the {self.name} scheme, or declare "
                                             "the project's markup in markup.toml (docs/landmarks.md)")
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

    def mirror_permutation(self) -> np.ndarray:
        """Index permutation taking the points to those of the left-right mirrored face (identity unpaired)."""
        perm = np.arange(self.n_points)
        for a, b in self.mirror_pairs:
            perm[a], perm[b] = b, a
        return perm

    def mesh(self, mean_xy: np.ndarray) -> np.ndarray:
        """Triangles (K, 3): the markup's own, else the Delaunay triangulation of a mean shape (n, 2)."""
        if self.triangles:
            return np.asarray(self.triangles, np.int64)
        from scipy.spatial import Delaunay

        return np.asarray(Delaunay(np.asarray(mean_xy, float)[:, :2]).simplices, np.int64)

    def mouth_points(self) -> tuple[int, int, int, int] | None:
        """(left corner, right corner, inner top, inner bottom) of an iBUG-style mouth (groups outer_lip of 12
        and inner_lip of 8 points), for mouth-opening measures; None when the markup has no such groups."""
        outer, inner = self.groups.get("outer_lip"), self.groups.get("inner_lip")
        if not outer or not inner or outer[1] - outer[0] != 12 or inner[1] - inner[0] != 8:
            return None
        return outer[0], outer[0] + 6, inner[0] + 2, inner[0] + 6

    def detector_index(self) -> np.ndarray:
        """For each point, the generic 68-point detector's index; InputError when the detector does not give
        every point of this markup (then frames are labelled by hand or imported)."""
        if self.detector_points is None or min(self.detector_points, default=-1) < 0:
            raise InputError(f"the generic 68-point detector does not give every point of the {self.name} markup",
                             hint="place or import landmarks by hand, or map every point with detector_points "
                                  "in markup.toml")
        return np.asarray(self.detector_points, np.int64)

    def point_groups(self) -> dict[str, np.ndarray]:
        """Drawing groups {name: point indices}; one group of all points when the markup names none."""
        if not self.groups:
            return {"points": np.arange(self.n_points)}
        return {k: np.arange(a, b) for k, (a, b) in self.groups.items()}

    def to_dict(self) -> dict:
        """JSON/TOML-ready description (stored with every model; markup.toml holds the same keys)."""
        d: dict = {"name": self.name, "n_points": self.n_points,
                   "groups": {k: list(v) for k, v in self.groups.items()},
                   "outer_eye_corners": list(self.outer_eye_corners) if self.outer_eye_corners else None,
                   "point_names": list(self.point_names), "mirror_pairs": [list(p) for p in self.mirror_pairs],
                   "triangles": [list(t) for t in self.triangles], "stable_points": list(self.stable_points)}
        if self.detector_points is not None:
            d["detector_points"] = list(self.detector_points)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Markup:
        """Inverse of to_dict (also reads markup.toml dictionaries and models saved before the extra keys)."""
        eyes = d.get("outer_eye_corners")
        det = d.get("detector_points")
        return cls(str(d["name"]), int(d["n_points"]),
                   {k: (int(v[0]), int(v[1])) for k, v in (d.get("groups") or {}).items()},
                   (int(eyes[0]), int(eyes[1])) if eyes else None,
                   tuple(str(s) for s in d.get("point_names") or ()),
                   tuple((int(a), int(b)) for a, b in d.get("mirror_pairs") or ()),
                   tuple((int(a), int(b), int(c)) for a, b, c in d.get("triangles") or ()),
                   tuple(int(i) for i in d.get("stable_points") or ()),
                   tuple(int(i) for i in det) if det is not None else None)


_IBUG68_PAIRS = ([(i, 16 - i) for i in range(8)] + [(17 + i, 26 - i) for i in range(5)] + [(31, 35), (32, 34)]
                 + [(36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46), (48, 54), (49, 53), (50, 52),
                    (55, 59), (56, 58), (60, 64), (61, 63), (65, 67)])

IBUG68 = Markup("ibug68", 68, {
    "jaw": (0, 17), "right_eyebrow": (17, 22), "left_eyebrow": (22, 27), "nose_bridge": (27, 31),
    "nostrils": (31, 36), "right_eye": (36, 42), "left_eye": (42, 48), "outer_lip": (48, 60),
    "inner_lip": (60, 68)}, outer_eye_corners=(36, 45), mirror_pairs=tuple(_IBUG68_PAIRS),
    stable_points=IBUG68_STABLE, detector_points=tuple(range(68)))

SCHEMES = {IBUG68.name: IBUG68}


def scheme_for(n_points: int) -> Markup:
    """The known scheme with this many points, else a generic one (no eye corners)."""
    for m in SCHEMES.values():
        if m.n_points == n_points:
            return m
    return Markup(f"generic{n_points}", n_points)


def project_markup(project) -> Markup:
    """The project's markup: its markup.toml, one inferred from its first annotation set, or iBUG 68."""
    d = project.markup()
    return IBUG68 if d is None else Markup.from_dict(d)


def markup_for(project, n_points: int) -> Markup:
    """The project's markup when it has `n_points` points, else the known scheme of that count (logged)."""
    m = project_markup(project)
    if m.n_points == n_points:
        return m
    other = scheme_for(n_points)
    LOG.log(logging.INFO if other.name in SCHEMES else logging.WARNING,
            "landmarks have %d points but the project's markup %s has %d; using %s", n_points, m.name, m.n_points,
            other.name)
    return other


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
