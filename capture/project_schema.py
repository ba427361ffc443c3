"""The schema of project.toml, checked before anything is built from it: types, ranges, unknown keys, names.

A plain-dataclass validator (no new dependency): each table is a dict of key -> Field (type, bounds,
required). `check_project(raw, path)` raises one InputError naming project.toml, the dotted key and what
is expected; `check_name(kind, name)` is the rule for take, camera and subject names (they become folder
and HDF5 group names, so no separators, no "..", nothing but letters, digits, "-" and "_").
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any

from capture.rig import Board, CameraSpec, Rig, Subject
from geometry.errors import InputError

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def check_name(kind: str, name: Any, path: str | None = None) -> str:
    """`name` if it is a safe take/camera/subject name, else InputError saying what is allowed."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise InputError(f"{kind} name {name!r} is not allowed", path=path,
                         hint="use letters, digits, '-' and '_' only (at most 64, no path separators or '..')")
    return name


@dataclass(frozen=True)
class Field:
    """One key of a table: its type ('int', 'float', 'str', 'bool', 'name', 'table', 'list'), bounds, need."""

    kind: str
    lo: float | None = None
    hi: float | None = None
    required: bool = False
    items: dict[str, Field] | None = None  # schema of a sub-table, or of each list item / table value
    each: bool = False  # items describe each value of a name-keyed table (takes, cameras of a take)


MEDIA = {"path": Field("str", required=True), "start_timecode": Field("str"),
         "offset_frames": Field("int", -10**9, 10**9), "info": Field("table")}
SUBJECT = {"name": Field("name", required=True), "cameras": Field("list"),
           "audio_channel": Field("int", 0, 1024)}
CAMERA = {"name": Field("name", required=True), "subject": Field("name", required=True),
          "position": Field("str"), "orientation": Field("str"),
          "width": Field("int", 1, 100_000), "height": Field("int", 1, 100_000)}
RIG = {"subjects": Field("list", items=SUBJECT), "cameras": Field("list", items=CAMERA), "pairs": Field("list"),
       "fps": Field("str"), "drop_frame": Field("bool"), "audio_rate_hz": Field("int", 1000, 384_000)}
BOARD = {"inner_cols": Field("int", 2, 100), "inner_rows": Field("int", 2, 100),
         "square_mm": Field("float", 1e-3, 10_000)}
TAKE = {"name": Field("name", required=True), "cameras": Field("table", items=MEDIA, each=True),
        "audio": Field("table", items=MEDIA, each=True), "frames": Field("int", 0, 10**9), "scene": Field("str")}
PROJECT = {"schema_version": Field("int", 1, None, required=True), "name": Field("str"),
           "rig": Field("table", items=RIG, required=True), "board": Field("table", items=BOARD),
           "takes": Field("table", items=TAKE, each=True),
           "calibration_media": Field("table", items=MEDIA, each=True), "stages": Field("table")}
_BOUND: dict[int, type] = {}  # id(schema table) -> the dataclass it describes (its fields are known keys)


def bind(schema: dict[str, Field], cls: type) -> None:
    """Declare that `schema` describes dataclass `cls`: a field added to `cls` later is a known key too
    (checked for nothing but presence), so a newer field never makes an older schema refuse a project."""
    _BOUND[id(schema)] = cls


def _known(schema: dict[str, Field]) -> set[str]:
    """Keys a table may hold: those with a schema entry and the fields of its dataclass."""
    cls = _BOUND.get(id(schema))
    return set(schema) | ({f.name for f in dataclasses.fields(cls)} if cls else set())


TYPES = {"int": int, "float": (int, float), "str": str, "bool": bool, "name": str, "table": dict, "list": list}
for _schema, _cls in ((SUBJECT, Subject), (CAMERA, CameraSpec), (RIG, Rig), (BOARD, Board)):
    bind(_schema, _cls)
TYPE_WORDS = {"int": "a whole number", "float": "a number", "str": "text", "bool": "true or false",
              "name": "a name", "table": "a table", "list": "a list"}


def check_project(raw: dict, path: str) -> None:
    """Raise InputError for the first entry of project.toml that breaks the schema (an empty file too)."""
    if not raw:
        raise InputError("project.toml is empty", path=path,
                         hint="restore it from a backup, or create a project with `headpose new DIR`")
    _check_table(raw, PROJECT, "", path)


def _check_table(table: dict, schema: dict[str, Field], where: str, path: str) -> None:
    """Check every key of one table against its schema (unknown and missing keys included)."""
    unknown = sorted(set(table) - _known(schema))
    if unknown:
        raise InputError(f"unknown key {where}{unknown[0]} in project.toml", path=path,
                         hint=f"remove it, or use one of {sorted(_known(schema))}")
    for key, spec in schema.items():
        if key in table:
            _check_value(table[key], spec, f"{where}{key}", path)
        elif spec.required:
            raise InputError(f"project.toml lacks {where}{key}", path=path, hint="restore the entry")


def _check_value(value: Any, spec: Field, key: str, path: str) -> None:
    """Check one value's type, range, name rule and nested tables."""
    bad_type = not isinstance(value, TYPES[spec.kind]) or (spec.kind in ("int", "float") and isinstance(value, bool))
    if bad_type:
        raise InputError(f"{key} = {value!r} should be {TYPE_WORDS[spec.kind]}", path=path, hint="fix project.toml")
    if spec.kind == "name":
        check_name(key, value, path)
    if spec.kind in ("int", "float"):
        _check_range(value, spec, key, path)
    if spec.items is None:
        return
    if spec.kind == "list":
        for i, item in enumerate(value):
            if not isinstance(item, dict):
                raise InputError(f"{key}[{i}] should be a table", path=path, hint="fix project.toml")
            _check_table(item, spec.items, f"{key}[{i}].", path)
    elif spec.each:
        for name, item in value.items():
            check_name(key, name, path)
            if not isinstance(item, dict):
                raise InputError(f"{key}.{name} should be a table", path=path, hint="fix project.toml")
            _check_table(item, spec.items, f"{key}.{name}.", path)
    else:
        _check_table(value, spec.items, f"{key}.", path)


def _check_range(value: float, spec: Field, key: str, path: str) -> None:
    """Refuse NaN/infinite numbers and numbers outside [lo, hi]."""
    low = spec.lo is not None and value < spec.lo
    high = spec.hi is not None and value > spec.hi
    if not math.isfinite(value) or low or high:
        lo = "" if spec.lo is None else f"{spec.lo:g}"
        hi = "" if spec.hi is None else f"{spec.hi:g}"
        raise InputError(f"{key} = {value!r} is out of range [{lo}, {hi}]", path=path, hint="fix project.toml")
