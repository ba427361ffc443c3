"""markup.toml: a project's landmark markup as plain data (read with tomllib, written with tomli_w).

A markup says how many points a face has and what they are: optional point names, named groups (index
ranges, for drawing), left/right mirror pairs, triangles (absent: Delaunay of the mean shape), default
stable-point candidates for pose, the two outer eye corners (landmark-error normaliser) and how the generic
detector's points map onto it (`detector_points`: one detector index per point, -1 where it has none).
The file lives beside project.toml; capture/ only validates and stores it, tracking.markup is the model.
docs/landmarks.md describes every key.
"""

from __future__ import annotations

import logging
import os
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from geometry.errors import InputError

MARKUP_FILE = "markup.toml"
LOG = logging.getLogger(__name__)
_INDEX_LISTS = ("stable_points", "outer_eye_corners", "detector_points")
_PAIR_LISTS = ("mirror_pairs", "triangles")
_NOTED: set[tuple[str, int]] = set()  # (project root, point count) whose inferred markup was logged


def _ints(value: Any, key: str, n_points: int, path: Path, width: int | None = None,
          allow_missing: bool = False) -> list:
    """A (nested) list of point indices, checked to lie in [0, n_points) (-1 allowed for allow_missing)."""
    try:
        arr = np.asarray(value, dtype=np.int64)
    except (TypeError, ValueError):
        raise InputError(f"{key} is not a list of point indices", path=path) from None
    if (width is None and arr.ndim != 1) or (width is not None and (arr.ndim != 2 or arr.shape[1] != width)):
        if not (arr.size == 0 and width is not None):
            raise InputError(f"{key} has shape {arr.shape}", path=path,
                             hint=f"expected a list of {'indices' if width is None else f'{width}-index lists'}")
    lo = -1 if allow_missing else 0
    if arr.size and (arr.min() < lo or arr.max() >= n_points):
        raise InputError(f"{key} indexes a point outside 0..{n_points - 1}", path=path)
    return arr.tolist()


def validate(raw: dict, path: str | os.PathLike = MARKUP_FILE) -> dict:
    """A checked markup dictionary (InputError naming the file and key otherwise)."""
    path = Path(path)
    raw = {k: v for k, v in raw.items() if v is not None and not (isinstance(v, list | dict) and not v)}
    try:
        name, n = raw["name"], raw["n_points"]
    except KeyError:
        n = name = None
    if not isinstance(name, str) or not isinstance(n, int) or isinstance(n, bool):
        raise InputError("markup needs a name (text) and a whole-number n_points", path=path,
                         hint='start the file with name = "..." and n_points = N') from None
    if not 3 <= n <= 100_000:
        raise InputError(f"n_points is {n}; a markup has 3..100000 points", path=path)
    out: dict[str, Any] = {"name": name, "n_points": n}
    names = raw.get("point_names")
    if names is not None:
        if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
            raise InputError(f"point_names = {names!r} is not a list of names", path=path,
                             hint="give one distinct name per point, in point order")
        if len(names) != n or len(set(names)) != n:
            raise InputError(f"point_names has {len(names)} names ({len(set(names))} distinct) for {n} points",
                             path=path, hint="give one distinct name per point, in point order")
        out["point_names"] = [str(s) for s in names]
    groups = {}
    if not isinstance(raw.get("groups") or {}, dict):
        raise InputError("groups is not a table of [start, stop] ranges", path=path)
    for g, span in (raw.get("groups") or {}).items():
        span = _ints(span, f"groups.{g}", n + 1, path)
        if len(span) != 2:
            raise InputError(f"group {g} is not a [start, stop] range", path=path)
        a, b = span
        if not 0 <= a < b <= n:
            raise InputError(f"group {g} = [{a}, {b}] is not a range inside 0..{n}", path=path)
        groups[str(g)] = [a, b]
    out["groups"] = groups
    for key in _PAIR_LISTS:
        if key in raw:
            out[key] = _ints(raw[key], key, n, path, width=2 if key == "mirror_pairs" else 3)
    for key in _INDEX_LISTS:
        if key in raw:
            out[key] = _ints(raw[key], key, n, path, allow_missing=key == "detector_points")
    if "outer_eye_corners" in out and len(out["outer_eye_corners"]) != 2:
        raise InputError("outer_eye_corners needs exactly two indices", path=path)
    if "detector_points" in out and len(out["detector_points"]) != n:
        raise InputError(f"detector_points has {len(out['detector_points'])} entries for {n} points", path=path)
    if "detector" in raw:
        out["detector"] = str(raw["detector"])
    return out


def read_markup(path: str | os.PathLike) -> dict:
    """Read and validate a markup.toml."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"cannot read the markup file ({e.strerror})", path=path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"markup file does not parse: {e}", path=path,
                         hint="fix the TOML syntax (docs/landmarks.md shows an example)") from None
    return validate(raw, path)


def write_markup(path: str | os.PathLike, markup: dict) -> Path:
    """Validate and write a markup dictionary as TOML (atomically, beside project.toml)."""
    from capture.project import _write_toml_atomic

    path = Path(path)
    data = validate(markup, path)
    _write_toml_atomic(path, {k: v for k, v in data.items() if v or k in ("name", "n_points")})
    return path


def inferred_markup(n_points: int, source: str, key: str = "") -> dict:
    """The markup of an annotation set without markup.toml: only its point count (logged once per `key`)."""
    if (key, n_points) not in _NOTED:
        _NOTED.add((key, n_points))
        LOG.warning("no markup.toml: using a %d-point markup inferred from %s (no names, mirror pairs or stable "
                    "points; triangles from the mean shape)", n_points, source)
    return {"name": f"inferred{n_points}", "n_points": int(n_points), "groups": {}, "inferred_from": source}


def project_markup(project) -> dict | None:
    """The project's markup: markup.toml, else one inferred from the first annotation set that is not 68
    points; None means the built-in iBUG 68."""
    path = Path(project.root) / MARKUP_FILE
    if path.exists():
        return read_markup(path)
    from capture.edits import read_annotations

    if not project.store.path.exists():
        return None
    cameras = project.store.keys("annotations")
    with project.store.read() as f:
        for cam in cameras:
            keys, shapes = read_annotations(f, cam)
            if len(keys) and shapes.shape[1] != 68:
                return inferred_markup(int(shapes.shape[1]), f"the annotations of {cam}", str(project.root))
    return None
