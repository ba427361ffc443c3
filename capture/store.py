"""The project's derived arrays in HDF5, sharded so that a write costs what it changes (see docs/store.md).

Layout (schema 2): `store.h5` is the project-level file (root attrs, calibration, annotations, utterances,
subjects); every child of a take, `/takes/<take>/<child>` (a camera stream, a subject's reconstruction,
the take's audio, its exclusions), lives in its own shard `store/takes/<take>/<child>.h5`, which holds
that subtree at its full path. `Store.read()` and `Store.transaction()` return an h5py-like facade that
routes every path to its file, opening files only when a path reaches them.

A transaction copies each file it touches to `<file>.tmp` (or starts it empty), writes there, fsyncs,
then commits all of them at once: a manifest `store/commit.json` naming the files is written atomically
(the commit point), each temp file is renamed over its target, and the manifest is removed. A store opened
with a manifest present finishes those renames first (roll forward), so a kill -9 at any instant leaves
either every file of a transaction old or every file new, each one openable.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from geometry.errors import InputError

SCHEMA_VERSION = 2
SOFTWARE = "headpose-workstation"
MANIFEST = "commit.json"
LOCK_FILE = "lock"
_HELD: dict[str, list] = {}  # shard folder -> [RLock, depth, fd] of this process's writer lock
_HELD_GUARD = threading.Lock()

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


def split_key(key: str) -> list[str]:
    """The components of an HDF5 path ('/takes/T01/A' -> ['takes', 'T01', 'A'])."""
    return [p for p in str(key).split("/") if p and p != "."]


def shard_of(key: str) -> str | None:
    """The shard name 'takes/<take>/<child>' holding `key`, or None when it lives in the project file."""
    parts = split_key(key)
    if len(parts) >= 3 and parts[0] == "takes":
        if ".." in parts[1:3]:
            raise InputError(f"invalid store path {key!r}")
        return "/".join(parts[:3])
    return None


class Store:
    """Handle on a project's store (store.h5 plus shards); validates it on construction.

    Damaged and newer-schema files are refused untouched; a schema-1 store is migrated to schema 2 once
    (capture.store_migrate; the old file is kept as store.v1.h5); an interrupted commit is rolled forward.
    """

    def __init__(self, path: str | os.PathLike, *, migrate: bool = True, read_only: bool = False) -> None:
        self.path = Path(path)
        self.shard_dir = self.path.with_suffix("")
        self.read_only = read_only
        self.validate(migrate=migrate and not read_only)

    @classmethod
    def create(cls, path: str | os.PathLike) -> Store:
        """Write an empty store with the current schema version (refusing to replace any existing one)."""
        path = Path(path)
        shard_dir = path.with_suffix("")
        if path.exists() or any(shard_dir.glob("takes/*/*.h5")):
            raise InputError("a store already exists here; it was left untouched", path=path,
                             hint="open the project instead, or choose an empty folder")
        with new_h5(path) as f:
            init_root(f)
        (shard_dir / "takes").mkdir(parents=True, exist_ok=True)
        return cls(path)

    def validate(self, migrate: bool = True) -> None:
        """Refuse a missing, truncated, damaged or newer-schema store with one clear message."""
        version = file_schema(self.path)
        if version < SCHEMA_VERSION and migrate:
            from capture.store_migrate import migrate_v1

            migrate_v1(self)
            version = file_schema(self.path)
        if version < SCHEMA_VERSION:
            raise InputError(f"store has schema {version} and needs migrating to schema {SCHEMA_VERSION}; "
                             "nothing was changed", path=self.path,
                             hint=f"run `headpose migrate {self.path.parent}` (it keeps a backup)")
        if self.read_only:  # a reader recovers nothing and creates no lock file
            if (self.shard_dir / MANIFEST).exists():
                raise InputError("the store has an unfinished commit (a writer was interrupted); nothing was "
                                 "changed", path=self.shard_dir / MANIFEST,
                                 hint=f"run `headpose migrate {self.path.parent}` to finish it")
            return
        roll_forward(self.shard_dir)

    def shard_path(self, name: str) -> Path:
        """The file of shard 'takes/<take>/<child>'."""
        return self.shard_dir / f"{name}.h5"

    def take_names(self) -> list[str]:
        """Takes that have at least one shard on disk."""
        d = self.shard_dir / "takes"
        if not d.is_dir():
            return []
        return sorted(e.name for e in os.scandir(d) if e.is_dir() and any(_shard_files(Path(e.path))))

    def child_names(self, take: str) -> list[str]:
        """Children of /takes/<take> that have a shard on disk."""
        return sorted(p.name[:-3] for p in _shard_files(self.shard_dir / "takes" / take))

    @contextlib.contextmanager
    def read(self) -> Iterator[StoreView]:
        """Open the store read-only; files are opened on first use and closed on exit."""
        files = _Files(self, write=False)
        try:
            yield StoreView(files, "/")
        finally:
            files.close()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[StoreView]:
        """A writable view; on success every touched file is replaced atomically, on error none is.

        Writers are serialised by an exclusive lock on store/lock (across processes; re-entrant within one
        thread), so two transactions never share temp files and an open never recovers a live commit."""
        with writer_lock(self.shard_dir):
            files = _Files(self, write=True)
            try:
                yield StoreView(files, "/")
            except BaseException:
                files.discard()
                raise
            files.commit()

    def array(self, key: str) -> np.ndarray | None:
        """The dataset at `key` as an array, or None when absent (opens only the file holding it)."""
        with self.read() as f:
            obj = f.get(key)
            return obj[()] if isinstance(obj, h5py.Dataset) else None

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


def init_root(f: h5py.File) -> None:
    """Root attributes and top-level groups of a new project file."""
    f.attrs["schema_version"] = SCHEMA_VERSION
    f.attrs["software"] = SOFTWARE
    f.attrs["software_version"] = software_version()
    f.attrs["journal_seq"] = 0
    f.attrs["commit_seq"] = 0
    for g in ("takes", "calibration", "annotations"):
        f.require_group(g)


def file_schema(path: Path, kind: str = "store") -> int:
    """schema_version of an HDF5 store file; InputError when missing, damaged or newer."""
    if not path.exists():
        raise InputError(f"{kind} file is missing", path=path,
                         hint="restore it from a backup, or create the project again")
    with open_checked(path, "r", kind) as f:
        return int(f.attrs.get("schema_version", -1))


def open_checked(path: Path, mode: str = "r", kind: str = "store shard", shown: Path | None = None) -> h5py.File:
    """Open an HDF5 store file, refusing (InputError naming `shown`, default `path`) a damaged, foreign or
    newer-schema one; the caller closes it."""
    shown = shown or path
    try:
        f = h5py.File(path, mode)
    except OSError:
        raise InputError(f"{kind} is damaged or truncated and cannot be opened; it was left untouched",
                         path=shown, hint=f"restore {shown.name} from a backup") from None
    version = int(f.attrs.get("schema_version", -1))
    if version < 0 or version > SCHEMA_VERSION:
        f.close()
        if version < 0:
            raise InputError("not a head-pose workstation store (no schema_version)", path=shown)
        raise InputError(f"{kind} was written by a newer version (schema {version} > {SCHEMA_VERSION})",
                         path=shown, hint="upgrade headpose-workstation to open it")
    return f


@contextlib.contextmanager
def writer_lock(shard_dir: Path, blocking: bool = True) -> Iterator[bool]:
    """Hold the store's writer lock (flock on store/lock; a killed holder releases it); yields whether it
    was taken (always, when blocking)."""
    key = str(shard_dir.resolve())
    with _HELD_GUARD:
        entry = _HELD.setdefault(key, [threading.RLock(), 0, None])
    if not entry[0].acquire(blocking=blocking):
        yield False
        return
    try:
        if not blocking and entry[1] > 0:  # this thread is inside its own transaction: not to be recovered
            yield False
            return
        if entry[1] == 0:
            if shard_dir.is_symlink() and shard_dir.resolve().parent != shard_dir.parent.resolve():
                raise InputError("the store's shard folder is a symlink leading out of the project; refusing to "
                                 "write through it", path=shard_dir, hint="move the folder back into the project")
            shard_dir.mkdir(parents=True, exist_ok=True)
            try:
                fd = os.open(shard_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
            except OSError as e:
                raise InputError(f"cannot open the store's writer lock ({e.strerror})", path=shard_dir / LOCK_FILE,
                                 hint="it must be a plain file inside the project (not a symlink)") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
            except BlockingIOError:
                os.close(fd)
                yield False
                return
            entry[2] = fd
        entry[1] += 1
        try:
            yield True
        finally:
            entry[1] -= 1
            if entry[1] == 0:
                os.close(entry[2])  # releases the flock
                entry[2] = None
    finally:
        entry[0].release()


def roll_forward(shard_dir: Path) -> None:
    """Finish a commit that a crash interrupted after its manifest was written; drop stale temp files.

    Skipped while another writer holds the lock (its commit is alive, not interrupted)."""
    if not shard_dir.is_dir():
        return
    with writer_lock(shard_dir, blocking=False) as mine:
        if mine:
            _recover(shard_dir)


def _recover(shard_dir: Path) -> None:
    """Roll an interrupted commit forward and delete temp files no commit refers to."""
    manifest = shard_dir / MANIFEST
    if manifest.exists():
        plan = read_manifest(manifest)
        _apply_plan(shard_dir.parent, plan)
        manifest.unlink()
        fsync_dir(shard_dir)
    for tmp in shard_dir.glob("takes/*/*.tmp"):
        tmp.unlink()


def read_manifest(manifest: Path) -> dict[str, Any]:
    """A commit manifest, refused (never acted on) unless it is a JSON object whose `replace` and `remove`
    lists name only store files: store.h5 or a shard store/takes/<take>/<child>.h5, inside the project."""
    root = manifest.parent.parent
    try:
        plan = json.loads(manifest.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError, OSError):
        raise InputError("commit manifest is damaged; it was left untouched", path=manifest,
                         hint="restore the store from a backup") from None
    if not isinstance(plan, dict):
        raise InputError("commit manifest is not a JSON object; it was left untouched", path=manifest)
    shard_dir = manifest.parent.name
    for key in ("replace", "remove"):
        names = plan.get(key, [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InputError(f"commit manifest: {key!r} is not a list of file names; it was left untouched",
                             path=manifest)
        for rel in names:
            parts = Path(rel).parts
            ok = (not Path(rel).is_absolute() and ".." not in parts and rel.endswith(".h5") and
                  (parts == (f"{shard_dir}.h5",) or (len(parts) == 4 and parts[:2] == (shard_dir, "takes"))))
            target = (root / rel).resolve() if ok else None
            if not ok or (root.resolve() not in target.parents):
                raise InputError(f"commit manifest names {rel!r}, which is not a file of this store; nothing "
                                 "was acted on", path=manifest, hint="remove the manifest or restore a backup")
    return plan


def _apply_plan(root: Path, plan: dict[str, Any]) -> None:
    """Rename each committed temp file over its target and remove deleted shards (idempotent)."""
    dirs = set()
    for rel in plan.get("replace", []):
        target = root / rel
        tmp = target.with_suffix(target.suffix + ".tmp")
        if tmp.exists():
            os.replace(tmp, target)
        dirs.add(target.parent)
    for rel in plan.get("remove", []):
        target = root / rel
        if target.exists():
            target.unlink()
        dirs.add(target.parent)
    for d in dirs:
        if d.exists():
            fsync_dir(d)


def _shard_files(take_dir: Path) -> Iterator[Path]:
    """Shard files (*.h5) of one take folder."""
    if take_dir.is_dir():
        for e in os.scandir(take_dir):
            if e.name.endswith(".h5") and e.is_file():
                yield Path(e.path)


class _Files:
    """The files one read or transaction has open: the project file and shards, each opened on first use."""

    def __init__(self, store: Store, write: bool) -> None:
        self.store = store
        self.write = write
        self.open: dict[str, h5py.File] = {}     # "" = project file, else shard name
        self.removed: set[str] = set()           # shards deleted in this transaction

    def target(self, name: str) -> Path:
        """The committed file of `name` ("" is the project file)."""
        return self.store.path if name == "" else self.store.shard_path(name)

    def get(self, name: str, create: bool = False) -> h5py.File | None:
        """The open file of `name`; None when a shard does not exist (and `create` is false)."""
        if name in self.open:
            return self.open[name]
        target = self.target(name)
        exists = target.exists() and name not in self.removed
        if not exists and not (create and self.write):
            return None
        self.open[name] = self._open(name, target, exists)
        return self.open[name]

    def _open(self, name: str, target: Path, exists: bool) -> h5py.File:
        """Open read-only, or (transaction) a temp copy / a new temp file; damaged shards are refused."""
        if not self.write:
            return open_checked(target) if name else h5py.File(target, "r")
        tmp = target.with_suffix(".h5.tmp")
        tmp.parent.mkdir(parents=True, exist_ok=True)
        if exists:
            shutil.copyfile(target, tmp)
            try:
                return open_checked(tmp, "r+", shown=target)
            except InputError:
                tmp.unlink()
                raise
        f = h5py.File(tmp, "w")
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["shard"] = name
        self.removed.discard(name)
        return f

    def contains(self, name: str, path: str) -> bool:
        """Whether `path` exists in file `name`; a shard not yet open is peeked into and closed again, so a
        scan over every stream (as `info` does) keeps no file open, and a transaction copies nothing for it."""
        if name and name not in self.open:
            target = self.target(name)
            if not target.exists() or name in self.removed:
                return False
            with open_checked(target) as f:
                return path in f
        f = self.get(name)
        return f is not None and path in f

    def remove(self, name: str) -> None:
        """Delete a whole shard in this transaction."""
        f = self.open.pop(name, None)
        if f is not None:
            path = Path(f.filename)
            f.close()
            path.unlink()
        self.removed.add(name)

    def take_names(self) -> list[str]:
        """Takes with shards (committed or in this transaction), plus take groups of the project file."""
        names = {n.split("/")[1] for n in self.open if n} | set(self.store.take_names())
        names = {t for t in names if self.child_names(t)}
        return sorted(names | set(self.project_keys("/takes")))

    def has_take(self, take: str) -> bool:
        """Whether /takes/<take> exists (a shard or a project-file group)."""
        return bool(self.child_names(take)) or take in self.project_keys("/takes")

    def project_keys(self, group: str) -> list[str]:
        """Members of a project-file group, without copying the project file into a transaction."""
        if "" in self.open or not self.write:
            proj = self.get("")
            return list(proj[group].keys()) if group in proj else []
        with h5py.File(self.store.path, "r") as proj:
            return list(proj[group].keys()) if group in proj else []

    def child_names(self, take: str) -> list[str]:
        """Children of /takes/<take> in shards."""
        disk = {f"takes/{take}/{c}" for c in self.store.child_names(take)}
        mine = {n for n in self.open if n and n.split("/")[1] == take}
        return sorted(n.split("/")[2] for n in (disk | mine) - self.removed)

    def close(self) -> None:
        """Close every open file."""
        for f in self.open.values():
            f.close()
        self.open.clear()

    def discard(self) -> None:
        """Drop a failed transaction's temp files."""
        tmps = [Path(f.filename) for f in self.open.values()]
        self.close()
        for t in tmps:
            if t.exists():
                t.unlink()

    def commit(self) -> None:
        """fsync every temp file, write the manifest (the commit point), rename each, remove the manifest."""
        seq = time.time_ns()
        names = list(self.open)
        for f in self.open.values():
            f.attrs["commit_seq"] = seq
            f.flush()
        tmps = [Path(f.filename) for f in self.open.values()]
        self.close()
        for t in tmps:
            _fsync_file(t)
        root = self.store.path.parent
        plan = {"seq": seq, "replace": [os.path.relpath(self.target(n), root) for n in names],
                "remove": [os.path.relpath(self.target(n), root) for n in sorted(self.removed)]}
        if not plan["replace"] and not plan["remove"]:
            return
        if len(names) == 1 and not self.removed:
            _apply_plan(root, plan)  # one file: its rename is the commit point
            return
        manifest = self.store.shard_dir / MANIFEST
        manifest.parent.mkdir(parents=True, exist_ok=True)
        _write_atomic(manifest, json.dumps(plan).encode())
        _apply_plan(root, plan)
        manifest.unlink()
        fsync_dir(manifest.parent)


class StoreView:
    """An h5py-like group over the sharded store: `f[key]`, `in`, `get`, `create_dataset`, `require_group`,
    `create_group`, `del`, `attrs`, `keys()`/iteration; paths inside a shard return real h5py objects."""

    def __init__(self, files: _Files, path: str) -> None:
        self._files = files
        self.name = "/" + "/".join(split_key(path))

    # -- routing ---------------------------------------------------------------------------------
    def _abs(self, key: str) -> str:
        """Absolute path of `key` relative to this view."""
        key = str(key)
        return "/" + "/".join(split_key(key if key.startswith("/") else f"{self.name}/{key}"))

    def _virtual(self, path: str) -> bool:
        """Whether `path` is one of the facade's own levels: /, /takes, /takes/<take>."""
        parts = split_key(path)
        return len(parts) == 0 or (parts[0] == "takes" and len(parts) <= 2)

    def _file(self, path: str, create: bool = False) -> h5py.File | None:
        """The file holding `path` (None: a shard that does not exist)."""
        name = shard_of(path)
        return self._files.get(name or "", create=create)

    # -- h5py group protocol ---------------------------------------------------------------------
    def __getitem__(self, key: str) -> Any:
        path = self._abs(key)
        if self._virtual(path):
            if path not in self:
                raise KeyError(f"{path} not in store")
            return StoreView(self._files, path)
        f = self._file(path)
        if f is None or path not in f:
            raise KeyError(f"{path} not in store")
        return f[path]

    def get(self, key: str, default: Any = None) -> Any:
        """The object at `key`, or `default`."""
        try:
            return self[key]
        except KeyError:
            return default

    def __contains__(self, key: str) -> bool:
        path = self._abs(key)
        parts = split_key(path)
        if not parts:
            return True
        if parts == ["takes"]:
            return True
        if self._virtual(path):
            return self._files.has_take(parts[1])
        return self._files.contains(shard_of(path) or "", path)

    def keys(self) -> list[str]:
        """Member names."""
        parts = split_key(self.name)
        if not parts:
            return sorted(set(self._files.project_keys("/")) | {"takes"})
        if parts == ["takes"]:
            return self._files.take_names()
        return self._files.child_names(parts[1])

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())

    def items(self) -> list[tuple[str, Any]]:
        """(name, object) pairs."""
        return [(k, self[k]) for k in self.keys()]

    def values(self) -> list[Any]:
        """Member objects."""
        return [self[k] for k in self.keys()]

    @property
    def attrs(self) -> h5py.AttributeManager:
        """Attributes: the project file's root or take group."""
        proj = self._files.get("")
        if self.name == "/":
            return proj.attrs
        if self._files.write:
            return proj.require_group(self.name).attrs
        return proj[self.name].attrs if self.name in proj else _EMPTY_ATTRS

    def require_group(self, key: str) -> Any:
        """The group at `key`, created when missing."""
        path = self._abs(key)
        if self._virtual(path):
            return StoreView(self._files, path)
        return self._file(path, create=True).require_group(path)

    def create_group(self, key: str) -> Any:
        """A new group at `key`."""
        path = self._abs(key)
        if self._virtual(path):
            return StoreView(self._files, path)
        return self._file(path, create=True).create_group(path)

    def create_dataset(self, key: str, *args: Any, **kwargs: Any) -> h5py.Dataset:
        """A new dataset at `key` (h5py arguments)."""
        path = self._abs(key)
        if self._virtual(path) and path.startswith("/takes"):
            raise InputError(f"cannot store a dataset at {path}: use /takes/<take>/<name>")
        return self._file(path, create=True).create_dataset(path, *args, **kwargs)

    def __setitem__(self, key: str, value: Any) -> None:
        path = self._abs(key)
        if self._virtual(path) and path.startswith("/takes"):
            raise InputError(f"cannot store a dataset at {path}: use /takes/<take>/<name>")
        self._file(path, create=True)[path] = value

    def __delitem__(self, key: str) -> None:
        path = self._abs(key)
        parts = split_key(path)
        if self._virtual(path):
            if len(parts) < 2:
                raise InputError(f"cannot delete {path}")
            for child in self._files.child_names(parts[1]):
                self._files.remove(f"takes/{parts[1]}/{child}")
            proj = self._files.get("")
            if path in proj:
                del proj[path]
            return
        if len(parts) == 3 and shard_of(path):
            if path not in self:
                raise KeyError(path)
            self._files.remove(shard_of(path))
            return
        f = self._file(path)
        if f is None:
            raise KeyError(path)
        del f[path]


class _NoAttrs(dict):
    """Attributes of a take group that has none (read-only view)."""


_EMPTY_ATTRS = _NoAttrs()


def write_array(f: Any, key: str, data: np.ndarray, *, units: str,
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


def _write_atomic(path: Path, data: bytes) -> None:
    """Write bytes to `path` via a fsynced temp file and a rename."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def _fsync_file(path: Path) -> None:
    """fsync a file's contents to disk."""
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())
