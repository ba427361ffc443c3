"""The edit journal: append-only JSON lines, each fsynced before the edit counts as acknowledged.

Every manual edit is a record {"seq", "time", "op", "args", "crc"}. A record is acknowledged once
`Journal.append` returns (the bytes are on disk). A torn last line (a crash mid-write) fails its CRC
and is ignored; it was never acknowledged. Records are replayed into store.h5 by `replay_into`, through the
journal's own `Appliers` (the edit kinds it accepts), built explicitly by `register_appliers()`: no module
registers anything as a side effect of being imported.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py

from capture import edits, utterance_edits
from capture.store import Store, fsync_dir
from geometry.errors import InputError

JOURNAL_FILE = "edits.jsonl"
LOCK_FILE = "edits.lock"
Applier = Callable[[h5py.File, dict[str, Any]], None]
BatchApplier = Callable[[h5py.File, list[dict[str, Any]]], None]


@dataclass(frozen=True)
class Appliers:
    """The edit kinds a journal accepts: per kind the function applying one record to an open store file, and
    optionally one applying a run of consecutive records at once (same result, fewer I/Os)."""

    single: dict[str, Applier]
    batch: dict[str, BatchApplier] = field(default_factory=dict)


def register_appliers() -> Appliers:
    """The project journal's edit kinds, listed explicitly: landmark/annotation edits and utterance edits."""
    return Appliers({**edits.APPLIERS, **utterance_edits.APPLIERS}, dict(edits.BATCH_APPLIERS))


def _crc(op: str, args: dict) -> int:
    return zlib.crc32(json.dumps([op, args], sort_keys=True, separators=(",", ":")).encode())


class Journal:
    """Append-only, fsynced record of manual edits in `<project>/journal/edits.jsonl`.

    Sequence numbers are allocated under an exclusive lock on journal/edits.lock, from the durable maximum
    (the newest valid record on disk, or the store's applied `journal_seq` when that is higher: a deleted
    journal restarts above it), never from a number held in memory, so two processes appending at once never
    share one. A torn last line is cut off, with a note, before the next record is written after it."""

    def __init__(self, folder: str | os.PathLike, appliers: Appliers | None = None,
                 floor: Callable[[], int] | None = None) -> None:
        self.appliers = appliers if appliers is not None else register_appliers()
        self.folder = Path(folder)  # created on the first append: opening a project never writes
        self.path = self.folder / JOURNAL_FILE
        self.floor = floor or (lambda: 0)
        self.notes: list[str] = []
        self._scan: tuple[tuple[int, int, int], int] | None = None  # (file identity, max seq) of the last scan
        self._last_seq = 0

    def append(self, op: str, **args: Any) -> int:
        """Write one edit and fsync it; returns its sequence number once it is durable."""
        if op not in self.appliers.single:
            raise InputError(f"unknown edit kind {op!r}")
        check_record(op, args, self.path)
        if self.folder.is_symlink() or self.path.is_symlink():
            raise InputError("the journal is a symlink; refusing to write through it", path=self.folder,
                             hint="the journal lives inside the project: replace the link with the folder itself")
        if not self.folder.is_dir():
            self.folder.mkdir(parents=True, exist_ok=True)
            fsync_dir(self.folder.parent)
        with _flocked(self.folder / LOCK_FILE):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW, 0o644)
            try:
                new = os.fstat(fd).st_size == 0
                self._cut_torn_tail(fd)
                seq = max(self._durable_max(fd), int(self.floor())) + 1
                line = json.dumps({"seq": seq, "time": time.time(), "op": op, "args": args,
                                   "crc": _crc(op, args)}, separators=(",", ":")) + "\n"
                os.write(fd, line.encode("utf-8"))
                os.fsync(fd)
                st = os.fstat(fd)
                self._scan = ((st.st_ino, st.st_size, st.st_mtime_ns), seq)
            finally:
                os.close(fd)
            if new:
                fsync_dir(self.folder)
        self._last_seq = seq
        return seq

    def _cut_torn_tail(self, fd: int) -> None:
        """Truncate a last line that has no newline (a crash mid-write; never acknowledged), with a note."""
        size = os.fstat(fd).st_size
        if size == 0 or os.pread(fd, 1, size - 1) == b"\n":
            return
        block = min(size, 1 << 20)
        tail = os.pread(fd, block, size - block)
        cut = tail.rfind(b"\n")
        keep = size - block + cut + 1 if cut >= 0 else (0 if block == size else size)
        os.ftruncate(fd, keep)
        os.fsync(fd)
        note = (f"{self.path}: its last line was torn (a crash mid-write; never acknowledged); "
                f"{size - keep} bytes were cut before the next edit")
        self.notes.append(note)
        print(f"headpose: note: {note}", file=sys.stderr)
        self._scan = None

    def _durable_max(self, fd: int) -> int:
        """The newest valid seq on disk (rescanned unless the file is exactly as this process left it)."""
        st = os.fstat(fd)
        ident = (st.st_ino, st.st_size, st.st_mtime_ns)
        if self._scan is not None and self._scan[0] == ident:
            return self._scan[1]
        top = max((r["seq"] for r in self.records()), default=0)
        self._scan = (ident, top)
        return top

    @property
    def last_seq(self) -> int:
        """Sequence number of the newest durable record (on disk, or already applied to the store)."""
        return max(max((r["seq"] for r in self.records()), default=0), int(self.floor()))

    def records(self, after: int = 0) -> Iterator[dict[str, Any]]:
        """Valid records with seq > after, in order; torn or corrupt lines are skipped."""
        if not self.path.exists():
            return
        with open(self.path, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                try:
                    rec = json.loads(line)
                    if rec["crc"] != _crc(rec["op"], rec["args"]) or not isinstance(rec["seq"], int):
                        continue
                except (ValueError, KeyError, TypeError):
                    continue
                if rec["seq"] > after:
                    yield rec

    def close(self) -> None:
        """Nothing stays open between appends (kept for the callers that close a journal)."""


@contextlib.contextmanager
def _flocked(path: Path) -> Iterator[None]:
    """Hold an exclusive flock on `path` (opened without following a symlink) for the block."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as e:
        raise InputError(f"cannot open the journal lock ({e.strerror})", path=path,
                         hint="it must be a plain file inside the project (not a symlink)") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _whole(v: Any) -> bool:
    """Whether `v` is an int (not a bool)."""
    return isinstance(v, int) and not isinstance(v, bool)


def check_record(op: str, args: dict[str, Any], path: Path | None = None) -> None:
    """Refuse a record whose frame numbers are negative or not whole, or whose points are not finite."""
    for key in ("frame", "start", "stop", "frames", "n_points"):
        v = args.get(key)
        if key == "frames" and isinstance(v, list):
            bad = [x for x in v if not _whole(x) or x < 0]
            if bad:
                raise InputError(f"journal record {op}: frames {bad[:3]} are not frame numbers >= 0", path=path)
        elif v is not None and not (_whole(v) and v >= 0):
            raise InputError(f"journal record {op}: {key} = {v!r} is not a whole number >= 0", path=path)
    if _whole(args.get("start")) and _whole(args.get("stop")) and args["stop"] < args["start"]:
        raise InputError(f"journal record {op}: stop {args['stop']} is before start {args['start']}", path=path)
    xy = args.get("xy")
    if xy is not None:
        import numpy as np

        try:
            a = np.asarray(xy, float)
        except (TypeError, ValueError):
            raise InputError(f"journal record {op}: xy is not a list of points", path=path) from None
        if np.isinf(a).any() or (np.abs(np.nan_to_num(a)) > 1e6).any():  # NaN: a point taken away
            raise InputError(f"journal record {op}: xy holds points outside +-1e6 px", path=path)


def replay_into(journal: Journal, store: Store) -> int:
    """Apply every record newer than the store's `journal_seq` in one atomic transaction; returns the count."""
    done = int(store.attrs("/").get("journal_seq", 0))
    pending = list(journal.records(after=done))
    if not pending:
        return 0
    appliers = journal.appliers
    for rec in pending:
        check_record(rec["op"], rec["args"] if isinstance(rec["args"], dict) else {}, journal.path)
        if rec["op"] not in appliers.single:
            raise InputError(f"journal record {rec['seq']} has unknown kind {rec['op']!r}",
                             path=journal.path, hint="upgrade headpose-workstation")
    with store.transaction() as f:  # touches (copies) only the shards the records edit
        for op, run in _runs(pending):
            if op in appliers.batch:
                appliers.batch[op](f, [r["args"] for r in run])
            else:
                for rec in run:
                    appliers.single[op](f, rec["args"])
        f.attrs["journal_seq"] = pending[-1]["seq"]
    return len(pending)


def _runs(records: list[dict[str, Any]]) -> Iterator[tuple[str, list[dict[str, Any]]]]:
    """Consecutive records of the same kind, in order."""
    run: list[dict[str, Any]] = []
    for rec in records:
        if run and rec["op"] != run[0]["op"]:
            yield run[0]["op"], run
            run = []
        run.append(rec)
    if run:
        yield run[0]["op"], run
