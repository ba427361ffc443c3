"""One-way migration of a schema-1 store (one store.h5 holding everything) to the sharded schema 2.

The new layout is built beside the old file (store.migrating/, store.h5.tmp), compared with it bit for
bit (every dataset's dtype, shape and bytes, every attribute), and only then committed: the shard folder
is renamed into place, the old file is kept as store.v1.h5 (a hard link), and the new project file is
renamed over store.h5. A crash before that last rename leaves a schema-1 store.h5, so the next open
simply migrates again.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import h5py
import numpy as np

from capture.store import SCHEMA_VERSION, Store, _fsync_file, fsync_dir
from geometry.errors import InputError

V1_FILE_SUFFIX = ".v1.h5"
BLOCK_ROWS = 1 << 16


def migrate_v1(store: Store) -> None:
    """Migrate `store` (schema 1) in place to schema 2, keeping the old file as store.v1.h5."""
    src = store.path
    building = src.with_suffix(".migrating")
    tmp_project = src.with_suffix(".h5.tmp")
    shards = sorted(store.shard_dir.glob("takes/*/*.h5"))
    if shards:
        raise InputError(f"store.h5 says schema 1, but {store.shard_dir.name}/ already holds {len(shards)} "
                         "shard(s) of a schema-2 store; nothing was changed", path=src,
                         hint="set store.h5's schema_version back to 2, or restore store.h5 from a backup")
    for leftover in (building, store.shard_dir):
        if leftover.exists():
            shutil.rmtree(leftover)  # an earlier migration that never committed (store.h5 is still v1)
    with h5py.File(src, "r") as old:
        _split(old, tmp_project, building)
        mismatch = _first_difference(old, tmp_project, building)
    if mismatch:
        shutil.rmtree(building)
        tmp_project.unlink()
        raise InputError(f"migration to schema {SCHEMA_VERSION} did not reproduce {mismatch}; store left as is",
                         path=src, hint="report this; the schema-1 store is unchanged")
    _fsync_tree(building)
    _fsync_file(tmp_project)
    os.replace(building, store.shard_dir)
    kept = src.with_suffix(V1_FILE_SUFFIX)
    if kept.exists():
        kept.unlink()
    os.link(src, kept)
    os.replace(tmp_project, src)
    fsync_dir(src.parent)


def _split(old: h5py.File, project_path: Path, shard_root: Path) -> None:
    """Copy the project-level part of `old` into project_path and each take child into its shard."""
    with h5py.File(project_path, "w") as proj:
        for k, v in old.attrs.items():
            proj.attrs[k] = v
        proj.attrs["schema_version"] = SCHEMA_VERSION
        proj.attrs["commit_seq"] = 0
        for name in old:
            if name != "takes":
                old.copy(old[name], proj, name=name)
        takes = proj.require_group("takes")
        for k, v in old["takes"].attrs.items() if "takes" in old else ():
            takes.attrs[k] = v
        for take in old.get("takes", {}):
            tg = old["takes"][take]
            if len(tg.attrs):
                g = takes.require_group(take)
                for k, v in tg.attrs.items():
                    g.attrs[k] = v
            for child in tg:
                _write_shard(tg[child], shard_root / "takes" / take / f"{child}.h5", f"takes/{take}/{child}")
    (shard_root / "takes").mkdir(parents=True, exist_ok=True)


def _write_shard(obj: h5py.Group | h5py.Dataset, path: Path, name: str) -> None:
    """One shard file holding `obj` at its full path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["shard"] = name
        f.attrs["commit_seq"] = 0
        parent = f.require_group(str(Path(name).parent))
        obj.file.copy(obj, parent, name=Path(name).name)


def _first_difference(old: h5py.File, project_path: Path, shard_root: Path) -> str | None:
    """The first object of `old` whose data or attributes differ in the new layout (None: identical)."""
    probe = Store.__new__(Store)
    probe.path, probe.shard_dir = project_path, shard_root
    with probe.read() as new:
        found: list[str] = []

        def visit(name: str, obj: h5py.Group | h5py.Dataset) -> None:
            if found:
                return
            if name not in new:
                found.append(name)
                return
            other = new[name]
            if isinstance(obj, h5py.Dataset) and not _same_dataset(obj, other):
                found.append(name)
            elif not _same_attrs(obj.attrs, other.attrs):
                found.append(f"{name} (attributes)")

        old.visititems(visit)
        skip = {"schema_version", "commit_seq"}
        if not found and not _same_attrs(old.attrs, new.attrs, skip):
            found.append("/ (attributes)")
    return found[0] if found else None


def _same_dataset(a: h5py.Dataset, b: h5py.Dataset) -> bool:
    """dtype, shape and every byte equal (compared in row blocks, so memory stays bounded)."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.shape == () or a.size == 0:
        return _same_value(a[()], b[()])
    return all(_same_value(a[i:i + BLOCK_ROWS], b[i:i + BLOCK_ROWS]) for i in range(0, a.shape[0], BLOCK_ROWS))


def _same_value(x: object, y: object) -> bool:
    """Bit-for-bit equality of two values read from HDF5 (object arrays compared element-wise)."""
    xa, ya = np.asarray(x), np.asarray(y)
    if xa.dtype.kind == "O":
        return xa.shape == ya.shape and all(u == v for u, v in zip(xa.ravel().tolist(), ya.ravel().tolist()))
    return xa.dtype == ya.dtype and xa.shape == ya.shape and xa.tobytes() == ya.tobytes()


def _same_attrs(a: h5py.AttributeManager, b: h5py.AttributeManager, skip: set[str] = frozenset()) -> bool:
    """Same attribute names and values."""
    names = set(a.keys()) - skip
    if names != set(b.keys()) - skip:
        return False
    return all(_same_value(a[k], b[k]) for k in names)


def _fsync_tree(root: Path) -> None:
    """fsync every file and folder under root."""
    for dirpath, _, files in os.walk(root):
        for name in files:
            _fsync_file(Path(dirpath) / name)
        fsync_dir(Path(dirpath))
