"""Stage settings merged in layers: defaults, then project.toml's [stages.<stage>], then explicit overrides.

Dict-valued settings (per-subject or per-camera tables such as reconstruction's `reference` and `stable`)
merge key by key, recursively, so an override for one subject never drops another subject's entry.
"""

from __future__ import annotations

import copy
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
