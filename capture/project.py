"""A project folder: project.toml (rig, takes, settings), store.h5, journal/, models/, exports/.

`Project.create` lays a folder out; `Project.open` validates everything and replays the journal, and
refuses damaged or newer files with one clear message naming the file (never rewriting them).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from capture.journal import Journal, register_appliers, replay_into
from capture.lock import project_lock
from capture.project_schema import MEDIA, PROJECT, TAKE, bind, check_name, check_project
from capture.rig import Board, Rig
from capture.store import Store, fsync_dir
from geometry.errors import InputError

PROJECT_FILE = "project.toml"
STORE_FILE = "store.h5"
PROJECT_SCHEMA = 1
SUBFOLDERS = ("journal", "models", "exports", "media")


@dataclass
class MediaRef:
    """A media file of a take: path (relative to the project, or absolute), timecode, frame offset."""

    path: str
    start_timecode: str | None = None
    offset_frames: int = 0
    info: dict[str, Any] = field(default_factory=dict)  # size, duration, frames, rate, hash

    def start_s(self, frame_rate: float) -> float:
        """Take time (s) of the file's first sample: the ingest sync (info offset_s), else offset_frames."""
        if "offset_s" in self.info:
            return float(self.info["offset_s"])
        return self.offset_frames / float(frame_rate)


@dataclass
class Take:
    """One recorded take: a video file per camera and an audio file per subject."""

    name: str
    cameras: dict[str, MediaRef] = field(default_factory=dict)
    audio: dict[str, MediaRef] = field(default_factory=dict)
    frames: int = 0
    scene: str = ""

    def to_dict(self) -> dict:
        """TOML-ready dictionary (None values dropped)."""
        return _drop_none(asdict(self))

    @classmethod
    def from_dict(cls, d: dict) -> Take:
        """Inverse of to_dict."""
        return cls(name=d["name"], cameras={k: MediaRef(**v) for k, v in d.get("cameras", {}).items()},
                   audio={k: MediaRef(**v) for k, v in d.get("audio", {}).items()},
                   frames=int(d.get("frames", 0)), scene=d.get("scene", ""))


@dataclass
class ProjectConfig:
    """Everything in project.toml."""

    name: str
    rig: Rig
    board: Board = field(default_factory=Board)
    takes: dict[str, Take] = field(default_factory=dict)
    calibration_media: dict[str, MediaRef] = field(default_factory=dict)
    stages: dict[str, dict] = field(default_factory=dict)
    schema_version: int = PROJECT_SCHEMA

    def to_dict(self) -> dict:
        """TOML-ready dictionary."""
        return _drop_none({
            "schema_version": self.schema_version, "name": self.name, "rig": self.rig.to_dict(),
            "board": asdict(self.board), "takes": {k: t.to_dict() for k, t in self.takes.items()},
            "calibration_media": {k: asdict(v) for k, v in self.calibration_media.items()},
            "stages": self.stages,
        })

    def validate(self) -> None:
        """Raise InputError when the rig is inconsistent or a take, camera or subject name is unsafe."""
        self.rig.validate()
        for s in self.rig.subjects:
            check_name("subject", s.name)
        for c in self.rig.cameras:
            check_name("camera", c.name)
        for key, take in self.takes.items():
            check_name("take", key)
            if take.name != key:
                raise InputError(f"take {key!r} is named {take.name!r} inside", hint="make the two names agree")

    @classmethod
    def from_dict(cls, d: dict) -> ProjectConfig:
        """Inverse of to_dict."""
        return cls(name=d.get("name", ""), rig=Rig.from_dict(d.get("rig", {})),
                   board=Board(**d.get("board", {})),
                   takes={k: Take.from_dict(v) for k, v in d.get("takes", {}).items()},
                   calibration_media={k: MediaRef(**v) for k, v in d.get("calibration_media", {}).items()},
                   stages=d.get("stages", {}), schema_version=int(d.get("schema_version", PROJECT_SCHEMA)))


class Project:
    """An open project folder."""

    replay_on_open = True  # False for a read-only session (gui --screenshot): opening never writes the project

    def __init__(self, root: Path, config: ProjectConfig, store: Store, *, read_only: bool = False) -> None:
        self.root = root
        self.config = config
        self.store = store
        self.read_only = read_only
        self._base: dict | None = config.to_dict()  # project.toml as last read or written (the merge base)
        self._scratch: Path | None = None
        self.journal = Journal(root / "journal", register_appliers(), floor=self._applied_seq)

    def _applied_seq(self) -> int:
        """The store's applied journal sequence number (the floor of the next journal record)."""
        try:
            return int(self.store.attrs("/").get("journal_seq", 0))
        except (InputError, OSError):
            return 0

    # -- life cycle -----------------------------------------------------------------------------
    @classmethod
    def create(cls, root: str | os.PathLike, rig: Rig, *, name: str | None = None,
               board: Board | None = None) -> Project:
        """Lay out a new project folder; refuses a folder that already holds a project."""
        root = Path(root)
        if (root / PROJECT_FILE).exists():
            raise InputError("a project already exists here", path=root / PROJECT_FILE,
                             hint="open it, or choose an empty folder")
        held = [n for n in (STORE_FILE, "store", "media", "journal") if _holds_data(root / n)]
        if held:
            raise InputError(f"this folder holds a project's data ({', '.join(held)}) but no project.toml; "
                             "nothing was changed", path=root,
                             hint="put its project.toml back, or create the new project in an empty folder")
        config = ProjectConfig(name=name or root.name, rig=rig, board=board or Board())
        config.validate()
        root.mkdir(parents=True, exist_ok=True)
        for sub in SUBFOLDERS:
            (root / sub).mkdir(exist_ok=True)
        _write_toml_atomic(root / PROJECT_FILE, config.to_dict())
        store = Store.create(root / STORE_FILE)
        return cls(root, config, store)

    @classmethod
    def open(cls, root: str | os.PathLike, *, replay: bool = True, read_only: bool = False,
             migrate: bool = False) -> Project:
        """Open and validate a project; replays journalled edits newer than the store. `read_only` (info,
        export, utterances list, corpus info, gui --screenshot) writes nothing at all: no migration, no
        commit recovery, no replay, no folders or lock files. A schema-1 store is migrated only with
        `migrate` (the `headpose migrate` command); otherwise it is refused with that hint."""
        root = Path(root)
        read_only = read_only or not cls.replay_on_open
        if root.name == PROJECT_FILE:
            root = root.parent
        toml_path = root / PROJECT_FILE
        if not toml_path.exists():
            raise InputError("not a project folder (no project.toml)", path=root,
                             hint="create one with `headpose new DIR` or `headpose demo`")
        try:
            raw = tomllib.loads(toml_path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"project.toml does not parse: {e}", path=toml_path,
                             hint="fix the syntax error; the file was left untouched") from None
        except UnicodeDecodeError:
            raise InputError("project.toml is not UTF-8 text", path=toml_path) from None
        version = raw.get("schema_version", PROJECT_SCHEMA)
        if isinstance(version, int) and not isinstance(version, bool) and version > PROJECT_SCHEMA:
            raise InputError(f"written by a newer version (schema {version} > {PROJECT_SCHEMA})",
                             path=toml_path, hint="upgrade headpose-workstation to open it")
        check_project(raw, str(toml_path))
        try:
            config = ProjectConfig.from_dict(raw)
            config.validate()
        except (TypeError, KeyError, ValueError) as e:
            if isinstance(e, InputError) and e.path:
                raise
            raise InputError(f"project.toml has an invalid entry: {e}", path=toml_path) from None
        store = Store(root / STORE_FILE, migrate=migrate and not read_only, read_only=read_only)
        project = cls(root, config, store, read_only=read_only)
        if replay and not read_only and project.pending_edits():
            project.checkpoint()
        return project

    def save_config(self) -> None:
        """Write project.toml atomically, holding the project lock (one writer at a time): read-modify-write,
        merging this session's changes (since it last read the file) into what is on disk now, so a take
        another process added meanwhile is kept."""
        self.config.validate()
        if self.read_only:
            raise InputError("this project was opened read-only", path=self.root / PROJECT_FILE)
        with project_lock(self.root):
            mine = self.config.to_dict()
            disk = _read_raw(self.root / PROJECT_FILE)
            merged = merge3(self._base, mine, disk) if disk is not None and self._base is not None else mine
            if merged != mine:
                fresh = ProjectConfig.from_dict(merged)
                fresh.validate()
                for name in ("name", "rig", "board", "takes", "calibration_media", "stages", "schema_version"):
                    setattr(self.config, name, getattr(fresh, name))
                merged = self.config.to_dict()
            _write_toml_atomic(self.root / PROJECT_FILE, merged)
            self._base = merged

    def close(self) -> None:
        """Release the journal handle and any scratch view of pending edits."""
        self.journal.close()
        if self._scratch is not None:
            import shutil

            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def with_pending_edits(self) -> Store:
        """The store as it will be once the journal is replayed, without writing the project: pending edits
        are applied to a scratch copy outside it (links to the unchanged files); the store itself when none."""
        if not self.pending_edits():
            return self.store
        import tempfile

        self._scratch = Path(tempfile.mkdtemp(prefix="headpose-view-"))
        (self._scratch / STORE_FILE).symlink_to(self.store.path.resolve())
        takes = self.store.shard_dir / "takes"
        for take in self.store.take_names():
            folder = self._scratch / "store" / "takes" / take
            folder.mkdir(parents=True)
            for child in self.store.child_names(take):
                (folder / f"{child}.h5").symlink_to((takes / take / f"{child}.h5").resolve())
        view = Store(self._scratch / STORE_FILE)
        try:
            replay_into(self.journal, view)  # a transaction replaces the links, never the files behind them
        except (KeyError, TypeError, IndexError, AttributeError) as e:
            raise InputError(f"a journal record has bad fields ({type(e).__name__}: {e})",
                             path=self.journal.path, hint="remove or fix that line") from None
        return view

    # -- paths and takes ------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """The project's display name."""
        return self.config.name

    def resolve(self, rel: str | os.PathLike) -> Path:
        """An absolute path for a path stored relative to the project root."""
        p = Path(rel)
        return p if p.is_absolute() else self.root / p

    def relative(self, path: str | os.PathLike) -> str:
        """A path relative to the project root where it lies inside, else absolute."""
        p = Path(path).resolve()
        try:
            return str(p.relative_to(self.root.resolve()))
        except ValueError:
            return str(p)

    def inside(self, path: str | os.PathLike) -> Path:
        """`path` resolved, refused unless it lies inside the project folder (every path the project writes)."""
        p = self.resolve(path).resolve()
        root = self.root.resolve()
        if p != root and root not in p.parents:
            raise InputError("refusing to write outside the project folder", path=p,
                             hint=f"the project writes only under {root}")
        return p

    def add_take(self, take: Take, *, replace: bool = False) -> None:
        """Register a take and save project.toml; an existing take is replaced only with `replace`."""
        check_name("take", take.name)
        if take.name in self.config.takes and not replace:
            raise InputError(f"take {take.name!r} already exists", path=self.root / PROJECT_FILE,
                             hint="pass --replace to replace it, or choose another take name")
        self.config.takes[take.name] = take
        self.save_config()

    def take(self, name: str) -> Take:
        """The take called `name`."""
        if name not in self.config.takes:
            raise InputError(f"no take named {name!r}", path=self.root / PROJECT_FILE,
                             hint=f"takes are {sorted(self.config.takes)}")
        return self.config.takes[name]

    def markup(self) -> dict | None:
        """The landmark markup as data (markup.toml, or inferred from annotations); None: built-in iBUG 68."""
        from capture.markup_io import project_markup

        return project_markup(self)

    def pending_edits(self) -> bool:
        """Whether the journal holds edits the store has not applied yet (a read-only check; re-reads the
        journal, which another process may have appended to)."""
        done = int(self.store.attrs("/").get("journal_seq", 0))
        return next(self.journal.records(after=done), None) is not None

    def checkpoint(self) -> int:
        """Apply journalled edits to store.h5 now (also done on open), holding the project lock."""
        if not self.pending_edits():
            return 0
        if self.read_only:
            return 0  # a read-only session applies nothing (see with_pending_edits for a view of them)
        with project_lock(self.root):
            try:
                return replay_into(self.journal, self.store)
            except (KeyError, TypeError, IndexError, AttributeError) as e:
                raise InputError(f"a journal record has bad fields ({type(e).__name__}: {e})",
                                 path=self.journal.path, hint="remove or fix that line; store.h5 was not changed"
                                 ) from None


for _schema, _cls in ((MEDIA, MediaRef), (TAKE, Take), (PROJECT, ProjectConfig)):
    bind(_schema, _cls)  # a field added to these classes is a known project.toml key


def _write_toml_atomic(path: Path, data: dict) -> None:
    """Write TOML to a uniquely named temp file beside it, fsync, rename over the target (temp removed on error)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            tomli_w.dump(data, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


_MISSING = object()


def merge3(base: dict, mine: dict, disk: dict, depth: int = 2) -> dict:
    """Three-way merge of project.toml dicts: keys this session changed since `base` come from `mine`, the
    rest from `disk` (another process's changes kept); tables merge key by key down to `depth` levels."""
    out = {}
    for k in [*disk, *(k for k in mine if k not in disk), *(k for k in base if k not in disk and k not in mine)]:
        b, m, d = base.get(k, _MISSING), mine.get(k, _MISSING), disk.get(k, _MISSING)
        if m == b:
            v = d
        elif d == b or d == m:
            v = m
        elif depth > 0 and all(isinstance(x, dict) for x in (m, d)):
            v = merge3(b if isinstance(b, dict) else {}, m, d, depth - 1)
        else:
            v = m  # both changed the same entry: this session's edit wins
        if v is not _MISSING:
            out[k] = v
    return out


def _read_raw(path: Path) -> dict | None:
    """project.toml as a dict, or None when it is missing or unreadable (then this session's copy is written)."""
    try:
        return ProjectConfig.from_dict(tomllib.loads(path.read_text(encoding="utf-8"))).to_dict()
    except (OSError, ValueError, TypeError, KeyError):
        return None


def _holds_data(path: Path) -> bool:
    """Whether a file exists at `path`, or a folder with anything in it."""
    if path.is_symlink() or path.is_file():
        return True
    return path.is_dir() and any(path.iterdir())


def _drop_none(d: Any) -> Any:
    """Recursively drop None values (TOML has no null)."""
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    if isinstance(d, list):
        return [_drop_none(v) for v in d]
    return d
