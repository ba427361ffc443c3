"""The stage contract and the one stage registry.

Every stage module of app/jobs has `Settings`, `Result`, `run` and `load`:

    Settings.for_project(project, **overrides)   defaults < project.toml [stages.<name>] < overrides, merged
                                                 deeply (per-subject / per-camera tables keep their siblings)
    run(ctx, project, settings) -> Result         does the work (progress and cancel through ctx) and ends with
                                                 `save_record(project, name, result)`: the one place it is saved
    load(project) -> Result | None                the record, checked against every output (None when one is gone)

`STAGES` lists every stage once, in pipeline order: its name (one spelling: module app/jobs/<name>.py, record
stages/<name>.json, table [stages.<name>], Pipeline row, CLI), title, the stages it needs and its outputs.
`status(project, name)` is derived from load(): not run / running / done / stale / failed, with the reason.
The CLI (`app/commands/_common.py run_stage`), the GUI's RunStageCommand and the demo start a stage only
through `execute`, which marks it running and keeps a failure's reason (docs/architecture.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import os
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar, TypeVar

import numpy as np

from app.jobs.base import Cancelled
from app.jobs.settings import check_paths, check_settings, layered
from geometry.errors import InputError

RECORDS = "stages"  # <project>/stages/<stage>.json: what each stage's run last produced
META = "_record"    # the record's own key: when it was saved, its outputs' and inputs' fingerprints
# tables an older project.toml used for a stage, read under the stage's own [stages.<name>]
LEGACY_TABLES = {"calibrate": "calibration", "track": "tracking", "reconstruct": "reconstruction",
                 "train": "training", "evaluate": "evaluation"}

S = TypeVar("S", bound="StageSettings")
R = TypeVar("R", bound="StageResult")


def plain(o: Any) -> Any:
    """A JSON-ready copy: numpy values and paths to Python, tuples to lists, dataclasses to dicts (the one
    conversion every record, `--json` output and `headpose info` goes through)."""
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


def to_json_text(o: Any, **kwargs: Any) -> str:
    """`o` as JSON text through `plain` (anything else left over as its str)."""
    return json.dumps(plain(o), default=str, **kwargs)


def stage_name(cls: type) -> str:
    """The registry name of the stage whose module defines `cls` (app.jobs.<name>)."""
    return cls.__module__.rsplit(".", 1)[-1]


@dataclass
class StageSettings:
    """Base of every stage's Settings: a dataclass of defaults; keys of the project's table that are no
    field land in `extra` (passed on as options where a stage takes free-form ones, e.g. training)."""

    TABLE: ClassVar[str] = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def tables(cls, project: Any) -> list[tuple[str, dict[str, Any]]]:
        """The project's tables for this stage, (name, table), older names first and [stages.<name>] last, each
        checked (a table, its settings typed and in range, its paths inside the project) under its own name."""
        stages = getattr(getattr(project, "config", None), "stages", None) or {}
        name = stage_name(cls)
        old = [t for t in (LEGACY_TABLES.get(name), cls.TABLE) if t and t != name]
        out = []
        for t in dict.fromkeys([*old, name]):
            raw = stages.get(t, {})
            if not isinstance(raw, dict):
                raise InputError(f"project.toml [stages] {t} = {raw!r} is not a table",
                                 hint=f"write it as a [stages.{name}] table of settings")
            check_settings(cls, raw, f"project.toml [stages.{t}]")
            check_paths(project, raw, f"project.toml [stages.{t}]")
            out.append((t, dict(raw)))
        return out

    @classmethod
    def table(cls, project: Any) -> dict[str, Any]:
        """The project's [stages.<name>] table, laid over the stage's older table name where a project has one."""
        merged: dict[str, Any] = {}
        for _, raw in cls.tables(project):
            merged = layered(merged, raw, {})
        return merged

    @classmethod
    def for_project(cls: type[S], project: Any, **overrides: Any) -> S:
        """Defaults, then project.toml's [stages.<name>], then the non-None overrides, each merged deeply
        (project None: a standalone run on files, defaults and overrides only)."""
        defaults = dataclasses.asdict(cls())
        table = cls.table(project)
        check_settings(cls, {k: v for k, v in overrides.items() if v is not None}, f"{stage_name(cls)} setting")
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


# -- outputs and their fingerprints ----------------------------------------------------------------------
# An output is "store:<key>" (a dataset of the project's store), "take:<name>" (a take of project.toml) or
# a file path (relative to the project, or absolute).

def _store_print(project: Any, key: str) -> str | None:
    """A dataset's fingerprint: its provenance, shape and first and last rows (None when absent); one read
    per key, since a read keeps every shard it opened until it ends."""
    with project.store.read() as f:
        if key not in f:
            return None
        ds = f[key]
        h = hashlib.sha1(str(ds.attrs.get("provenance", "")).encode())
        h.update(repr((ds.shape, str(ds.dtype))).encode())
        if ds.shape and ds.shape[0]:
            h.update(np.ascontiguousarray(ds[:2]).tobytes())
            h.update(np.ascontiguousarray(ds[-2:]).tobytes())
        return h.hexdigest()[:16]


def holding_file(project: Any, output: str) -> Path | None:
    """The file that holds an output: a store dataset's shard (or store.h5), a file output itself; None for a
    take (project.toml's entry)."""
    if output.startswith("store:"):
        from capture.store import shard_of

        name = shard_of(output[6:])
        return Path(project.store.path) if name is None else Path(project.store.shard_path(name))
    if output.startswith("take:"):
        return None
    p = Path(output)
    return p if p.is_absolute() else Path(project.root) / p


def _commit_seq(path: Path) -> str:
    """The store transaction that last wrote an HDF5 file (its root attribute commit_seq; '' when unknown)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("commit_seq", ""))
    except (OSError, ValueError):
        return ""


def file_stamp(path: Path | None) -> str | None:
    """A cheap mark of one file, 'inode:size:mtime_ns#commit_seq' (None when absent). The store never writes
    a file in place (a transaction writes a copy, stamps it with its commit_seq and renames it over), so a file
    with the same inode, size and time, or a copy of it with the same commit_seq, holds what it held."""
    if path is None:
        return None
    try:
        s = path.stat()
    except OSError:
        return None
    seq = _commit_seq(path) if path.suffix == ".h5" else ""
    return f"{s.st_ino}:{s.st_size}:{s.st_mtime_ns}#{seq}"


def same_stamp(path: Path | None, recorded: str | None) -> bool:
    """Whether the file still is the one `recorded` (file_stamp) marked: its stat, else (a copied project) the
    transaction that wrote it; a stat call for an unchanged file, one HDF5 open for a copied one."""
    if path is None or not recorded:
        return False
    fast, _, seq = str(recorded).partition("#")
    try:
        s = path.stat()
    except OSError:
        return False
    if f"{s.st_ino}:{s.st_size}:{s.st_mtime_ns}" == fast:
        return True
    return bool(seq) and path.suffix == ".h5" and _commit_seq(path) == seq


def stamp(project: Any, output: str) -> str | None:
    """The mark of the file holding a store output (None for other outputs: their fingerprint is cheap)."""
    return file_stamp(holding_file(project, output)) if output.startswith("store:") else None


def fingerprint(project: Any, output: str) -> str | None:
    """The output's fingerprint now (None when it does not exist)."""
    if output.startswith("store:"):
        return _store_print(project, output[6:])
    if output.startswith("take:"):
        take = getattr(project.config, "takes", {}).get(output[5:])
        return None if take is None else hashlib.sha1(to_json_text(take, sort_keys=True).encode()).hexdigest()[:16]
    p = Path(output)
    p = p if p.is_absolute() else Path(project.root) / p
    try:
        s = p.stat()
    except OSError:
        return None
    return f"{s.st_size}:{s.st_mtime_ns}"


def _relative(project: Any, path: str | Path) -> str:
    """A file output as a path relative to the project where it lies inside it."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path(project.root).resolve()))
    except ValueError:
        return str(p)


# -- records --------------------------------------------------------------------------------------------

def record_path(project: Any, stage: str, suffix: str = ".json") -> Path:
    """Where a stage's record lives (suffix .running / .failed: its run markers)."""
    return Path(project.root) / RECORDS / f"{stage}{suffix}"


def _write(path: Path, data: dict[str, Any]) -> None:
    """Write JSON atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1), encoding="utf-8")
    os.replace(tmp, path)


def _raw(project: Any, stage: str, suffix: str = ".json") -> dict[str, Any] | None:
    """A record file as a dict (None when absent or unreadable)."""
    try:
        data = json.loads(record_path(project, stage, suffix).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _prints(project: Any, outputs: list[str], known: dict[str, Any] | None = None) -> dict[str, str | None]:
    """{output: fingerprint now}. `known` (a record's meta): a store output whose file still has the mark the
    record saw keeps the recorded fingerprint without reading the store (a 6 h project has 700 streams)."""
    prints = (known or {}).get("outputs") or {}
    stamps = (known or {}).get("stamps") or {}
    out = {}
    for o in outputs:
        was = stamps.get(o)
        same = was is not None and o in prints and same_stamp(holding_file(project, o), was)
        out[o] = prints[o] if same else fingerprint(project, o)
    return out


def _stamps(project: Any, outputs: list[str]) -> dict[str, str]:
    """{store output: the mark of its file}, taken before the fingerprints (a write in between shows)."""
    return {o: v for o in outputs if (v := stamp(project, o)) is not None}


def save_record(project: Any, stage: str, result: R) -> R:
    """Write a stage's result as its record, with the fingerprints of its outputs and of the outputs of the
    stages it needs (staleness); returns it. A standalone run (project None) keeps no record."""
    if project is None:
        return result
    info = BY_NAME.get(stage)
    outputs = info.outputs_of(project, result) if info else []
    inputs = {}
    for need in info.needs if info else ():
        raw = _raw(project, need)
        inputs[need] = None if raw is None else raw.get(META, {}).get("outputs")
        if inputs[need] is not None:
            inputs[need] = _prints(project, list(inputs[need]), raw.get(META, {}))
    stamps = _stamps(project, outputs)
    meta = {"run": uuid.uuid4().hex, "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "outputs": _prints(project, outputs), "inputs": inputs, "stamps": stamps}
    from app.jobs.summaries import SUMMARY, write_summary
    from capture.outputs import inside

    path = inside(project.root, record_path(project, stage), "the stage record")  # no symlinked stages/ out
    previous = _raw(project, stage)
    summary = write_summary(project, stage, result, (previous or {}).get(SUMMARY))
    _write(path, {**result.to_json(), META: meta, **({SUMMARY: summary} if summary is not None else {})})
    return result


def read_record(project: Any, stage: str, cls: type[R]) -> R | None:
    """A stage's record as its Result class, or None when it never ran, the record is unreadable, or one of
    its outputs is gone. The Result's `changed` attribute lists outputs rewritten since (e.g. edited)."""
    if project is None:
        return None
    data = _raw(project, stage)
    if data is None:
        return None
    meta = data.pop(META, {}) or {}
    try:
        res = cls.from_json(data)
    except (ValueError, TypeError):
        return None
    now = _prints(project, list(meta.get("outputs", {})), meta)
    if any(v is None for v in now.values()):
        return None
    res.changed = [o for o, v in now.items() if v != meta["outputs"][o]]
    return res


# -- the registry ---------------------------------------------------------------------------------------

def _calibrate_outputs(project: Any, r: Any) -> list[str]:
    return [f"store:calibration/{c}/K" for c in r.cameras]


def _track_outputs(project: Any, r: Any) -> list[str]:
    return [f"store:takes/{s['take']}/{s['camera']}/{k}" for s in r.streams for k in ("landmarks", "status")]


def _reconstruct_outputs(project: Any, r: Any) -> list[str]:
    return [f"store:takes/{t}/{s}/pose" for t, subs in r.takes.items() for s in subs]


def _path_outputs(*names: str) -> Callable[[Any, Any], list[str]]:
    """Outputs from Result fields that hold a file path, or {name: path} tables of them."""
    def outputs(project: Any, r: Any) -> list[str]:
        out = []
        for n in names:
            v = getattr(r, n, "")
            for p in (v.values() if isinstance(v, dict) else [v]):
                if p:
                    out.append(_relative(project, p))
        return out
    return outputs


@dataclass(frozen=True)
class StageInfo:
    """One registry row: the stage's name (its module app/jobs/<name>.py), title, the stages whose outputs it
    reads, and its outputs (from its Result: what load() checks and what makes the stages after it stale)."""

    name: str
    title: str
    needs: tuple[str, ...] = ()
    outputs: Callable[[Any, Any], list[str]] = lambda project, result: []

    @property
    def module(self) -> ModuleType:
        """The stage's module in app/jobs (imported on first use: torch and friends stay unloaded)."""
        return importlib.import_module(f"app.jobs.{self.name}")

    def outputs_of(self, project: Any, result: Any) -> list[str]:
        """The outputs a Result names."""
        return list(self.outputs(project, result))


STAGES: list[StageInfo] = [
    StageInfo("ingest", "Ingest", (), lambda p, r: [f"take:{r.take}"] if r.take else []),
    StageInfo("calibrate", "Calibration", (), _calibrate_outputs),
    StageInfo("track", "Tracking", ("ingest",), _track_outputs),
    StageInfo("reconstruct", "Reconstruction", ("calibrate", "track"), _reconstruct_outputs),
    StageInfo("corpus", "Corpus", ("reconstruct",), _path_outputs("corpus")),
    StageInfo("train", "Training", ("corpus",), lambda p, r: [_relative(p, Path(r.run_dir) / "config.json")]
              if r.run_dir else []),
    StageInfo("evaluate", "Evaluation", ("train",), _path_outputs("files")),
    StageInfo("report", "Report", ("evaluate",), _path_outputs("report")),
]
BY_NAME = {s.name: s for s in STAGES}


def stage(name: str) -> StageInfo:
    """The registry entry of stage `name` (an older spelling, e.g. 'tracking', names the same stage)."""
    name = {v: k for k, v in LEGACY_TABLES.items()}.get(name, name)
    if name not in BY_NAME:
        raise InputError(f"unknown stage {name!r}", hint=f"stages: {', '.join(BY_NAME)}")
    return BY_NAME[name]


def execute(name: str, ctx: Any, project: Any, settings: StageSettings | None = None, **inputs: Any
            ) -> StageResult:
    """Run stage `name` through its contract with `settings` (None: the project's): marks it running while it
    runs and keeps the reason when it fails (a crash: bad input, InputError, is the caller's one line and
    changes nothing in the project); `inputs` are a stage's extra keyword inputs (a demo's truth)."""
    mod = stage(name).module
    st = settings if settings is not None else mod.Settings.for_project(project)
    if project is None:
        return mod.run(ctx, project, st, **inputs)
    running, failed = record_path(project, name, ".running"), record_path(project, name, ".failed")
    _write(running, {"pid": os.getpid(), "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    try:
        result = mod.run(ctx, project, st, **inputs)
    except (Cancelled, InputError):
        raise  # a cancelled run, or input refused (one line to the caller), leaves the stage where it stood
    except BaseException as e:
        reason = (str(e).splitlines() or [""])[0] or type(e).__name__
        _write(failed, {"reason": reason, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        raise
    else:
        failed.unlink(missing_ok=True)
        return result
    finally:
        running.unlink(missing_ok=True)


def load_stage(name: str, project: Any) -> StageResult | None:
    """What stage `name` last produced in `project` (None when it never ran or its outputs are gone)."""
    return stage(name).module.load(project)


# -- status ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StageStatus:
    """Where a stage stands: state is 'not run' | 'running' | 'done' | 'stale' | 'failed' (its last run
    crashed, or its process ended while it ran); `detail` says why;
    `saved` is when its record was written."""

    state: str
    detail: str = ""
    saved: str = ""


def process_alive(pid: int) -> bool:
    """Whether a process with this id runs."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def _describe(outputs: list[str]) -> str:
    """A short list of outputs for a status line."""
    names = [o.split(":", 1)[-1] for o in outputs]
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def status(project: Any, name: str) -> StageStatus:
    """Stage `name`'s state, derived from its load(): running (a live run's marker), failed (the last run's
    reason), not run (no record, or its outputs gone), stale (a stage it needs produced other outputs since
    it ran), done."""
    info = stage(name)
    marker = _raw(project, info.name, ".running")
    if marker is not None and process_alive(int(marker.get("pid", -1))):
        return StageStatus("running", f"since {marker.get('started', '')}")
    failed = _raw(project, info.name, ".failed")
    if marker is not None:
        return StageStatus("failed", f"interrupted: process {marker.get('pid')} ended while it ran")
    if failed is not None:
        return StageStatus("failed", str(failed.get("reason", "")), str(failed.get("time", "")))
    raw = _raw(project, info.name)
    result = info.module.load(project)
    meta = (raw or {}).get(META, {})
    saved = str(meta.get("saved", ""))
    if result is None:
        if raw is None:
            return StageStatus("not run", f"no {info.title.lower()} yet")
        gone = [o for o, v in _prints(project, list(meta.get("outputs", {}))).items() if v is None]
        return StageStatus("not run", f"its outputs are gone: {_describe(gone)}" if gone else "unreadable record")
    for need, recorded in meta.get("inputs", {}).items():
        need_raw = _raw(project, need)
        need_meta = {} if need_raw is None else need_raw.get(META, {})
        now = None if need_raw is None else _prints(project, list(need_meta.get("outputs", {})), need_meta)
        if recorded is not None and now != recorded:
            return StageStatus("stale", f"{stage(need).title.lower()} changed since it ran", saved)
    changed = getattr(result, "changed", [])
    detail = f"edited since it ran: {_describe(changed)}" if changed else (f"ran {saved}" if saved else "done")
    return StageStatus("done", detail, saved)


def statuses(project: Any) -> dict[str, StageStatus]:
    """Every stage's status, by name, in pipeline order."""
    return {s.name: status(project, s.name) for s in STAGES}
