"""store.h5: the project's derived arrays in HDF5, written atomically (see docs/store.md).

Readers open the file read-only for each access. Writers go through `Store.transaction()`, which works
on a copy and renames it over store.h5 only after it is flushed and fsynced, so a crash at any instant
leaves either the old or the new store, both openable.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from geometry.errors import InputError

SCHEMA_VERSION = 1
SOFTWARE = "headpose-workstation"

# Per-frame status codes of a tracked stream (/takes/<take>/<camera>/status).
STATUS = {"none": 0, "tracked": 1, "uncertain": 2, "failed": 3, "no_face": 4, "occluded": 5,
          "annotated": 6, "corrected": 7, "interpolated": 8}
STATUS_NAMES = {v: k for k, v in STATUS.items()}


def software_version() -> str:
    """This package's version string for provenance attributes."""
    try:
        from importlib.metadata import version

        return version("headpose-workstation")
    except Exception:  # noqa: BLE001 - running from a source tree
        return "0+unknown"


def fsync_dir(path: Path) -> None:
    """fsync a directory so a rename inside it is durable."""
    fd = os.open(str(path), os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def new_h5(path: str | os.PathLike) -> Iterator[h5py.File]:
    """Write a new HDF5 file atomically: into `<path>.tmp`, fsynced, renamed over `path` only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    ok = False
    try:
        with h5py.File(tmp, "w") as f:
            yield f
        _fsync_file(tmp)
        os.replace(tmp, path)
        fsync_dir(path.parent)
        ok = True
    finally:
        if not ok and tmp.exists():
            tmp.unlink()


class Store:
    """Handle on a project's store.h5; validates it on construction (damaged / newer files are refused)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.validate()

    @classmethod
    def create(cls, path: str | os.PathLike) -> Store:
        """Write an empty store with the current schema version."""
        path = Path(path)
        with new_h5(path) as f:
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["software"] = SOFTWARE
            f.attrs["software_version"] = software_version()
            f.attrs["journal_seq"] = 0
            f.create_group("takes")
            f.create_group("calibration")
            f.create_group("annotations")
        return cls(path)

    def validate(self) -> None:
        """Refuse a missing, truncated, damaged or newer-schema store with one clear message."""
        if not self.path.exists():
            raise InputError("store file is missing", path=self.path,
                             hint="restore it from a backup, or create the project again")
        try:
            with h5py.File(self.path, "r") as f:
                version = int(f.attrs.get("schema_version", -1))
        except OSError:
            raise InputError("store is damaged or truncated and cannot be opened; it was left untouched",
                             path=self.path, hint="restore store.h5 from a backup") from None
        if version < 0:
            raise InputError("not a head-pose workstation store (no schema_version)", path=self.path)
        if version > SCHEMA_VERSION:
            raise InputError(f"store was written by a newer version (schema {version} > {SCHEMA_VERSION})",
                             path=self.path, hint="upgrade headpose-workstation to open it")

    @contextlib.contextmanager
    def read(self) -> Iterator[h5py.File]:
        """Open the store read-only."""
        with h5py.File(self.path, "r") as f:
            yield f

    @contextlib.contextmanager
    def transaction(self) -> Iterator[h5py.File]:
        """Open a writable copy; on success it atomically replaces store.h5, on error it is discarded."""
        tmp = self.path.with_suffix(".h5.tmp")
        shutil.copyfile(self.path, tmp)
        ok = False
        try:
            with h5py.File(tmp, "r+") as f:
                yield f
                f.flush()
            _fsync_file(tmp)
            os.replace(tmp, self.path)
            fsync_dir(self.path.parent)
            ok = True
        finally:
            if not ok and tmp.exists():
                tmp.unlink()

    def array(self, key: str) -> np.ndarray | None:
        """The dataset at `key` as an array, or None when absent."""
        with self.read() as f:
            return f[key][()] if key in f else None

    def attrs(self, key: str = "/") -> dict[str, Any]:
        """Attributes of a group or dataset (JSON strings decoded)."""
        with self.read() as f:
            if key not in f:
                return {}
            return {k: _decode_attr(v) for k, v in f[key].attrs.items()}

    def keys(self, group: str = "/") -> list[str]:
        """Member names of a group (empty when absent)."""
        with self.read() as f:
            return sorted(f[group].keys()) if group in f else []

    def exists(self, key: str) -> bool:
        """Whether a group or dataset exists."""
        with self.read() as f:
            return key in f


def write_array(f: h5py.File | h5py.Group, key: str, data: np.ndarray, *, units: str,
                stage: str, parameters: dict | None = None, inputs: dict | None = None,
                **attrs: Any) -> h5py.Dataset:
    """Replace the dataset at `key` with `data`, recording units and provenance as attributes."""
    if key in f:
        del f[key]
    ds = f.create_dataset(key, data=np.asarray(data))
    ds.attrs["units"] = units
    ds.attrs["provenance"] = json.dumps({
        "stage": stage, "parameters": parameters or {}, "inputs": inputs or {},
        "software": SOFTWARE, "software_version": software_version(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    })
    for k, v in attrs.items():
        ds.attrs[k] = json.dumps(v) if isinstance(v, dict | list) else v
    return ds


def _decode_attr(v: Any) -> Any:
    """Decode bytes and JSON-looking strings stored as HDF5 attributes."""
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str) and v[:1] in "{[":
        try:
            return json.loads(v)
        except ValueError:
            return v
    if isinstance(v, np.generic):
        return v.item()
    return v


def _fsync_file(path: Path) -> None:
    """fsync a file's contents to disk."""
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())
