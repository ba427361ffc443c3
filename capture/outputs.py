"""The one output rule: how any command writes a file the user named (or a default under exports/, models/).

`resolve_output` settles the final name (the suffix a writer would add included) before any check, then
refuses: a path inside a project's managed tree (store, media, journal, project.toml, markup.toml, the
lock, stage records), any input of the command (same path or same inode), a folder, a missing folder, and
an existing file without `force`. `atomic_output` writes to a temp file in the same folder and renames it
into place only on success; on any error the partial file is removed, and a full disk is reported as one
line naming the file and the space it needed.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path

from geometry.errors import InputError

PROJECT_FILE = "project.toml"
# what a project manages itself: never a user's output (first component of the path inside the project)
MANAGED = ("store.h5", "store", "store.v1.h5", "store.migrating", "media", "journal", PROJECT_FILE,
           "markup.toml", ".lock", "stages", ".headpose-demo")


def final_name(out: str | os.PathLike, suffix: str | None = None) -> Path:
    """The path a writer really writes: `out` with `suffix` appended when it lacks it (numpy's rule)."""
    p = Path(os.path.abspath(Path(out).expanduser()))
    if suffix and not p.name.endswith(suffix):
        p = p.with_name(p.name + suffix)
    return p


def project_of(path: Path) -> Path | None:
    """The project folder holding `path` (the nearest parent with a project.toml), or None."""
    for parent in path.parents:
        if (parent / PROJECT_FILE).is_file():
            return parent
    return None


def managed_part(path: Path) -> tuple[Path, str] | None:
    """(project, managed name) when `path` (as written, or resolved) lies in a project's managed tree."""
    for p in dict.fromkeys((path, path.resolve())):
        root = project_of(p)
        if root is not None:
            rel = p.relative_to(root).parts
            if rel and rel[0] in MANAGED:
                return root, rel[0]
    return None


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file (same resolved path, or the same inode through a hard link)."""
    try:
        return a.resolve() == b.resolve() or os.path.samefile(a, b)
    except OSError:
        return False


def refuse_managed(path: Path, what: str = "--out") -> None:
    """InputError when `path` lies in a project's managed tree."""
    hit = managed_part(path)
    if hit is not None:
        root, name = hit
        raise InputError(f"{what} {path} is inside the project's own {name}; the project manages it",
                         path=root, hint="write the output elsewhere (e.g. the project's exports/ folder)")


def resolve_output(out: str | os.PathLike, inputs: Iterable[str | os.PathLike | None] = (), *,
                   force: bool = False, suffix: str | None = None, what: str = "--out",
                   parents: bool = False) -> Path:
    """The final output path once it is safe to write there (see the module docstring); InputError else.
    `parents`: the writer makes a missing folder itself (a report with its figures)."""
    p = final_name(out, suffix)
    refuse_managed(p, what)
    for src in inputs:
        if src is not None and same_file(p, Path(src).expanduser()):
            raise InputError(f"{what} {p} is also an input; it would be overwritten",
                             hint="write the result to another file")
    if p.is_dir():
        raise InputError(f"{what} {p} is a folder", hint="give a file name")
    if not parents and not p.parent.is_dir():
        raise InputError(f"{what} {p}: its folder does not exist", hint="create it first")
    if (p.exists() or p.is_symlink()) and not force:
        raise InputError(f"{what} {p} already exists", hint="pass --force to overwrite it, or choose another name")
    return p


def inside(root: str | os.PathLike, path: str | os.PathLike, what: str = "path") -> Path:
    """`path` (relative to `root`, or absolute) resolved through every symlink, refused unless inside `root`."""
    base = Path(root).resolve()
    p = Path(path)
    p = (p if p.is_absolute() else base / p).resolve()
    if p != base and base not in p.parents:
        raise InputError(f"{what} {p} lies outside the project folder (a symlink or '..' leads out)",
                         path=base, hint=f"the project writes only under {base}")
    return p


def temp_name(path: Path) -> Path:
    """A unique temp file beside `path` that keeps its suffix (writers pick the format from it)."""
    suffix = "".join(path.suffixes[-1:])
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{suffix}")


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp path beside `path`; on success rename it over `path`, on error remove it (full disk:
    one line naming the file and the space it needed)."""
    path = Path(path)
    tmp = temp_name(path)
    try:
        yield tmp
        if not tmp.exists():
            raise InputError("the writer produced no file", path=path)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        written = _size(tmp)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if is_disk_full(e):
            raise disk_full(path, written) from None
        raise


def _size(p: Path) -> int:
    """Size of `p` in bytes (0 when missing)."""
    try:
        return p.stat().st_size
    except OSError:
        return 0


def is_disk_full(e: BaseException) -> bool:
    """Whether an exception (OSError, or an HDF5 error carrying errno 28 in its text) is a full disk."""
    if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(e)
    return "No space left" in text or "errno = 28" in text


def disk_full(path: str | os.PathLike, written: int = 0, needed: int | None = None) -> InputError:
    """The one-line message of a full disk: the file, what it needed, what is free; nothing partial kept."""
    path = Path(path)
    free = _free_bytes(path.parent)
    need = f"it needed more than {_mb(max(written, needed or 0))}" if (written or needed) else "it needed more"
    return InputError(f"the disk is full writing {path.name} ({need}; {_mb(free)} free); nothing partial was kept",
                      path=path, hint="free some space and run the command again")


def _free_bytes(folder: Path) -> int:
    """Free bytes on the disk of `folder` (0 when unknown)."""
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return 0


def _mb(n: int) -> str:
    """Bytes as a short size."""
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n} bytes"
