"""One writer at a time: an advisory lock on PROJECT/.lock (fcntl.flock) that every writer holds.

The lock file holds the holder's PID and command, so a second writer that finds the project busy says who
holds it. flock locks die with their process (kill -9 included), so a crashed writer never leaves a stale
lock. The lock is re-entrant within one process (a command that saves project.toml several times, or a
job inside a locked command, takes it again for free). A waiting writer polls for HEADPOSE_LOCK_WAIT_S
seconds (default 30) and then refuses with one clear line.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from geometry.errors import InputError

LOCK_FILE = ".lock"
DEFAULT_WAIT_S = 30.0
POLL_S = 0.05

_held: dict[str, list] = {}  # resolved lock path -> [fd, depth]
_guard = threading.RLock()


def wait_s() -> float:
    """How long a writer waits for a busy project (HEADPOSE_LOCK_WAIT_S, default 30 s)."""
    try:
        return max(0.0, float(os.environ.get("HEADPOSE_LOCK_WAIT_S", DEFAULT_WAIT_S)))
    except ValueError:
        return DEFAULT_WAIT_S


def current_command() -> str:
    """A short description of this process for the lock file (the command line)."""
    argv = [os.path.basename(sys.argv[0]) if sys.argv else "python", *sys.argv[1:4]]
    return " ".join(argv)[:200]


def holder(root: str | os.PathLike) -> str:
    """Who holds the project's lock: 'PID n (command)', or '' when unknown (emptied on release)."""
    try:
        return (Path(root) / LOCK_FILE).read_text(encoding="utf-8").strip()
    except OSError:
        return ""


def held(root: str | os.PathLike) -> bool:
    """Whether this process holds the project's lock."""
    return str(Path(root).resolve() / LOCK_FILE) in _held


@contextlib.contextmanager
def project_lock(root: str | os.PathLike, command: str | None = None,
                 timeout_s: float | None = None) -> Iterator[None]:
    """Hold PROJECT/.lock exclusively for the block; waits up to `timeout_s`, then raises InputError."""
    path = Path(root).resolve() / LOCK_FILE  # the folder resolved, the lock file itself never followed
    key = str(path)
    with _guard:
        if key in _held:
            _held[key][1] += 1
        else:
            fd = _acquire(path, command or current_command(), wait_s() if timeout_s is None else timeout_s)
            _held[key] = [fd, 1]
    try:
        yield
    finally:
        with _guard:
            _release(key)


def _acquire(path: Path, command: str, timeout_s: float) -> int:
    """Open and flock the lock file (polling until `timeout_s`), then write our PID and command into it."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise InputError("the project lock is a symlink; refusing to follow it", path=path,
                             hint="remove the symlink (the lock is a plain file the workstation makes)") from None
        raise InputError(f"cannot create the project lock ({e.strerror})", path=path,
                         hint="the project folder must be writable to change the project") from None
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() >= deadline:
                who = holder(path.parent) or "another process"
                os.close(fd)
                raise InputError(f"{path.parent} is being written by {who}", path=None,
                                 hint="wait for it to finish and try again") from None
            time.sleep(POLL_S)
    os.ftruncate(fd, 0)
    os.write(fd, f"PID {os.getpid()} ({command})\n".encode())
    return fd


def _release(key: str) -> None:
    """Drop one level of a re-entrant hold; the last one unlocks and closes the file."""
    entry = _held[key]
    entry[1] -= 1
    if entry[1] == 0:
        del _held[key]
        with contextlib.suppress(OSError):
            os.ftruncate(entry[0], 0)  # holder() names only a live holder; a finished run leaves the file as it was
        fcntl.flock(entry[0], fcntl.LOCK_UN)
        os.close(entry[0])
