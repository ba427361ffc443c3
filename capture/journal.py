"""The edit journal: append-only JSON lines, each fsynced before the edit counts as acknowledged.

Every manual edit is a record {"seq", "time", "op", "args", "crc"}. A record is acknowledged once
`Journal.append` returns (the bytes are on disk). A torn last line (a crash mid-write) fails its CRC
and is ignored; it was never acknowledged. Records are replayed into store.h5 by `replay_into`, through the
journal's own `Appliers` (the edit kinds it accepts), built explicitly by `register_appliers()`: no module
registers anything as a side effect of being imported.
"""

from __future__ import annotations

import json
import os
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
    """Append-only, fsynced record of manual edits in `<project>/journal/edits.jsonl`."""

    def __init__(self, folder: str | os.PathLike, appliers: Appliers | None = None) -> None:
        self.appliers = appliers if appliers is not None else register_appliers()
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / JOURNAL_FILE
        self._last_seq = max((r["seq"] for r in self.records()), default=0)
        self._fh = None

    def append(self, op: str, **args: Any) -> int:
        """Write one edit and fsync it; returns its sequence number once it is durable."""
        if op not in self.appliers.single:
            raise InputError(f"unknown edit kind {op!r}")
        seq = self._last_seq + 1
        line = json.dumps({"seq": seq, "time": time.time(), "op": op, "args": args, "crc": _crc(op, args)},
                          separators=(",", ":")) + "\n"
        if self._fh is None:
            new = not self.path.exists()
            self._fh = open(self.path, "a", encoding="utf-8")
            if new:
                fsync_dir(self.folder)
        self._fh.write(line)
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._last_seq = seq
        return seq

    @property
    def last_seq(self) -> int:
        """Sequence number of the newest acknowledged record."""
        return self._last_seq

    def records(self, after: int = 0) -> Iterator[dict[str, Any]]:
        """Valid records with seq > after, in order; torn or corrupt lines are skipped."""
        if not self.path.exists():
            return
        with open(self.path, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                try:
                    rec = json.loads(line)
                    if rec["crc"] != _crc(rec["op"], rec["args"]):
                        continue
                except (ValueError, KeyError, TypeError):
                    continue
                if rec["seq"] > after:
                    yield rec

    def close(self) -> None:
        """Close the append handle."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def replay_into(journal: Journal, store: Store) -> int:
    """Apply every record newer than the store's `journal_seq` in one atomic transaction; returns the count."""
    done = int(store.attrs("/").get("journal_seq", 0))
    pending = list(journal.records(after=done))
    if not pending:
        return 0
    appliers = journal.appliers
    for rec in pending:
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
