"""The stage contract: every stage module of app/jobs has `Settings`, `Result`, `run` and `load`.

    Settings.for_project(project, **overrides)   defaults < project.toml [stages.<TABLE>] < overrides, merged
                                                 deeply (per-subject / per-camera tables keep their siblings)
    run(ctx, project, settings) -> Result         does the work (progress and cancel through ctx), saves a record
    load(project) -> Result | None                the read model of what the stage last produced

The CLI, the GUI's RunStageCommand, the Pipeline page, the report and `headpose info` start a stage only
through `run` and read it only through `load`. `STAGES` lists the stage modules in pipeline order; a new
stage is one more module with these four names and one more entry here (docs/architecture.md).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar, TypeVar

import numpy as np

from app.jobs.settings import check_paths, check_settings, layered

RECORDS = "stages"  # <project>/stages/<stage>.json: what each stage's run last produced

S = TypeVar("S", bound="StageSettings")
R = TypeVar("R", bound="StageResult")


def plain(o: Any) -> Any:
    """A JSON-ready copy: numpy values and paths to Python, tuples to lists, dataclasses to dicts."""
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return plain(dataclasses.asdict(o))
    if isinstance(o, dict):
        return {str(k): plain(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return plain(o.tolist())
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return o


@dataclass
class StageSettings:
    """Base of every stage's Settings: a dataclass of defaults; keys of the project's table that are no
    field land in `extra` (passed on as options where a stage takes free-form ones, e.g. training)."""

    TABLE: ClassVar[str] = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def for_project(cls: type[S], project: Any, **overrides: Any) -> S:
        """Defaults, then project.toml's [stages.<TABLE>], then the non-None overrides, each merged deeply
        (project None: a standalone run on files, defaults and overrides only)."""
        defaults = dataclasses.asdict(cls())
        raw = getattr(getattr(project, "config", None), "stages", {}).get(cls.TABLE, {})
        if not isinstance(raw, dict):
            from geometry.errors import InputError

            raise InputError(f"project.toml [stages] {cls.TABLE} = {raw!r} is not a table",
                             hint=f"write it as a [stages.{cls.TABLE}] table of settings")
        table = dict(raw)
        check_settings(cls, table, f"project.toml [stages.{cls.TABLE}]")
        check_paths(project, table, f"project.toml [stages.{cls.TABLE}]")
        check_settings(cls, {k: v for k, v in overrides.items() if v is not None}, f"{cls.TABLE} setting")
        merged = layered(defaults, table, overrides)
        names = {f.name for f in dataclasses.fields(cls)}
        extra = {**merged.pop("extra", {}), **{k: merged.pop(k) for k in list(merged) if k not in names}}
        return cls(**merged, extra=extra)

    def to_dict(self) -> dict[str, Any]:
        """Every setting as plain values (`extra` spread in)."""
        d = plain(self)
        return {**d.pop("extra"), **d}


@dataclass
class StageResult:
    """Base of every stage's Result: plain values and paths, the same whether run() returned it or
    load() read it back."""

    def to_json(self) -> dict[str, Any]:
        """The result as JSON-ready plain values."""
        return json.loads(json.dumps(plain(self)))

    @classmethod
    def from_json(cls: type[R], data: dict[str, Any]) -> R:
        """A Result from to_json's output (unknown keys ignored, missing ones defaulted)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def record_path(project: Any, stage: str) -> Path:
    """Where a stage's record lives."""
    return Path(project.root) / RECORDS / f"{stage}.json"


def save_record(project: Any, stage: str, result: R) -> R:
    """Write a stage's result as its record (atomically: a reader never sees half a file); returns it.
    A standalone run (project None) keeps no record."""
    if project is None:
        return result
    from capture.outputs import inside

    path = record_path(project, stage)
    path.parent.mkdir(parents=True, exist_ok=True)
    path = inside(project.root, path, "the stage record")  # a symlinked stages/ leading out is refused
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(result.to_json(), indent=1), encoding="utf-8")
    os.replace(tmp, path)
    return result


def read_record(project: Any, stage: str, cls: type[R]) -> R | None:
    """A stage's record as its Result class, or None when it never ran (or the record is unreadable)."""
    if project is None:
        return None
    path = record_path(project, stage)
    try:
        return cls.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError):
        return None


@dataclass(frozen=True)
class StageInfo:
    """One registry entry: the module's short name, its title and the stages whose outputs it reads."""

    name: str
    title: str
    needs: tuple[str, ...] = ()

    @property
    def module(self) -> ModuleType:
        """The stage's module in app/jobs (imported on first use: torch and friends stay unloaded)."""
        return importlib.import_module(f"app.jobs.{self.name}")


STAGES: list[StageInfo] = [
    StageInfo("ingest", "Ingest"),
    StageInfo("calibrate", "Calibration"),
    StageInfo("track", "Tracking", ("ingest",)),
    StageInfo("reconstruct", "Reconstruction", ("calibrate", "track")),
    StageInfo("corpus", "Corpus", ("reconstruct",)),
    StageInfo("train", "Training", ("corpus",)),
    StageInfo("evaluate", "Evaluation", ("train",)),
    StageInfo("report", "Report", ("train",)),
]
BY_NAME = {s.name: s for s in STAGES}


def stage(name: str) -> StageInfo:
    """The registry entry of stage `name`."""
    from geometry.errors import InputError

    if name not in BY_NAME:
        raise InputError(f"unknown stage {name!r}", hint=f"stages: {', '.join(BY_NAME)}")
    return BY_NAME[name]


def run_stage(name: str, ctx: Any, project: Any, settings: StageSettings | None = None,
              **overrides: Any) -> StageResult:
    """Run stage `name` with `settings` (default: the project's, with `overrides` laid over them)."""
    mod = stage(name).module
    return mod.run(ctx, project, settings if settings is not None else mod.Settings.for_project(project, **overrides))


def load_stage(name: str, project: Any) -> StageResult | None:
    """What stage `name` last produced in `project` (None when it never ran)."""
    return stage(name).module.load(project)
