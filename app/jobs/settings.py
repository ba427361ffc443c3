"""Stage settings merged in layers: defaults, then project.toml's [stages.<stage>], then explicit overrides.

Dict-valued settings (per-subject or per-camera tables such as reconstruction's `reference` and `stable`)
merge key by key, recursively, so an override for one subject never drops another subject's entry.

`check_settings` is the schema of a stage's table, read off its Settings dataclass: each field's type, and its
range (declared in the field's metadata under RANGE, else by the naming convention below); every number finite.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from collections.abc import Callable
from typing import Any


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """A new dict: `base` with `override` laid over it; nested dicts merge, everything else replaces."""
    out = copy.deepcopy(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def layered(defaults: dict[str, Any], project_stage: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Defaults, then the project's stage table, then the non-None overrides, each merged deeply."""
    s = deep_merge(defaults, project_stage)
    return deep_merge(s, {k: v for k, v in overrides.items() if v is not None})


# -- schema of the [stages.<stage>] tables: types from each Settings dataclass, ranges from field metadata --
RANGE = "range"  # field(metadata={RANGE: (lo, hi)}): a stage declares a setting's allowed closed range
_MISSING = object()
# ranges by naming convention, for fields that declare none (units in names: _hz, _px, _s, _mm)
_CONVENTION: list[tuple[Callable[[str], bool], tuple[float | None, float | None]]] = [
    (lambda n: n.endswith("_fraction"), (0.0, 1.0)),
    (lambda n: n in ("workers", "nproc", "stride", "max_views", "pca_components", "reference_frames",
                     "samples", "min_piece_frames", "epochs", "repeats"), (1, None)),
    (lambda n: n.startswith("max_") or n.endswith("_iterations") or n in ("start", "stop"), (0, None)),
    (lambda n: n.endswith(("_hz", "_px", "_s", "_mm", "_deg")), (0.0, None)),
]
_BOUND = 1e12  # no count or size in a stage table is larger than this


def setting_range(f: dataclasses.Field) -> tuple[float | None, float | None] | None:
    """The allowed range of a setting: its field's metadata, else the naming convention, else None."""
    if RANGE in f.metadata:
        return f.metadata[RANGE]
    return next((r for test, r in _CONVENTION if test(f.name)), None)


def check_settings(cls: type, table: dict[str, Any], where: str) -> None:
    """Refuse (InputError, one line naming `where` and the key) a stage table whose values have the wrong
    type, lie outside their range, or are not finite; keys that are no field (free-form `extra` options)
    are only checked to be finite."""
    from geometry.errors import InputError

    if not isinstance(table, dict):
        raise InputError(f"{where} is not a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    for key, value in table.items():
        _finite(value, f"{where} {key}")
        f = fields.get(key)
        if f is None or key == "extra" or value is None:
            continue
        kind = _kind(hints.get(key, Any), value)
        if kind is None:
            raise InputError(f"{where} {key} = {value!r} has the wrong type (expected {_describe(hints[key])})",
                             hint="fix the value in project.toml")
        rng = setting_range(f)
        if rng is not None and kind in (int, float):
            lo, hi = rng
            if (lo is not None and value < lo) or (hi is not None and value > hi) or abs(value) > _BOUND:
                raise InputError(f"{where} {key} = {value!r} is outside its range {_span(lo, hi)}",
                                 hint="fix the value in project.toml")


OUTPUT_KEYS = ("out",)  # settings naming a file or folder a stage writes


def check_paths(project: Any, table: dict[str, Any], where: str) -> None:
    """Refuse an output path in a stage table (relative ones are relative to the project) that lies in the
    project's managed tree (store, media, journal, project.toml): the one output rule of capture/outputs.py."""
    from pathlib import Path

    from capture.outputs import refuse_managed

    root = getattr(project, "root", None)
    for key in OUTPUT_KEYS:
        value = table.get(key)
        if root is not None and isinstance(value, str) and value:
            p = Path(value).expanduser()
            refuse_managed(p if p.is_absolute() else Path(root).absolute() / p, f"{where} {key}")


def _finite(value: Any, where: str) -> None:
    """Refuse NaN or infinite numbers anywhere in a value (TOML has nan and inf literals)."""
    from geometry.errors import InputError

    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{where} = {value!r} is not a finite number", hint="fix the value in project.toml")
    if isinstance(value, dict):
        for k, v in value.items():
            _finite(v, f"{where}.{k}")
    if isinstance(value, list):
        for v in value:
            _finite(v, where)


def _kind(hint: Any, value: Any) -> type | None:
    """The matching type of `value` under a type hint (int, float, str, bool, list, dict, object), or None."""
    if hint is Any:
        return object
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            if arg is not type(None) and (k := _kind(arg, value)) is not None:
                return k
        return None
    base = origin or hint
    if base is bool:
        return bool if isinstance(value, bool) else None
    if isinstance(value, bool):
        return None
    if base is int:
        return int if isinstance(value, int) else None
    if base is float:
        return float if isinstance(value, int | float) else None
    if base in (list, tuple):
        return list if isinstance(value, list) else None
    if base is dict:
        return dict if isinstance(value, dict) else None
    if base is str:
        return str if isinstance(value, str) else None
    return object


def _describe(hint: Any) -> str:
    """A type hint in words."""
    names = {int: "a whole number", float: "a number", str: "text", bool: "true or false", list: "a list",
             dict: "a table"}
    args = [a for a in (typing.get_args(hint) or (hint,)) if a is not type(None)]
    return " or ".join(names.get(typing.get_origin(a) or a, str(a)) for a in args)


def _span(lo: float | None, hi: float | None) -> str:
    """A range in words."""
    if hi is None:
        return f">= {lo:g}"
    if lo is None:
        return f"<= {hi:g}"
    return f"{lo:g}..{hi:g}"
