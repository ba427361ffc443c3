"""Rater codes, each rater's clip order, and the responses: one JSON-lines file per rater, appended and fsynced.

A rater's order is a function of the study seed and the rater code alone, so a rater who reloads, or comes back
after the server restarted, gets the same order and resumes after their last stored answer. The order is
balanced: the clips of each condition are shuffled, then dealt in rounds holding one clip of every condition,
each round in its own random order.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import threading
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from geometry.errors import InputError
from learning.study_score import Trial

RATER_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,39}$")
ANSWER_FIELDS = ("rater", "clip", "index", "answer", "ms_after_end", "replays", "watched_ms", "received_utc")


def normalise_rater(code: object) -> str | None:
    """The rater code in its stored form (trimmed, lower case), or None when it is not a valid code."""
    if not isinstance(code, str):
        return None
    c = code.strip().lower()
    return c if RATER_RE.match(c) else None


def rater_order(manifest: dict, rater: str) -> list[str]:
    """The clip ids in the order this rater sees them (seeded by study seed and rater code; balanced)."""
    digest = hashlib.sha256(f"{manifest.get('seed', 0)}:{rater}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    by_cond: dict[str, list[str]] = {}
    for c in manifest["clips"]:
        by_cond.setdefault(c["condition"], []).append(c["id"])
    decks = [list(rng.permutation(ids)) for _, ids in sorted(by_cond.items())]
    order: list[str] = []
    for k in range(max(len(d) for d in decks)):
        rnd = [d[k] for d in decks if k < len(d)]
        order += [rnd[i] for i in rng.permutation(len(rnd))]
    return [str(x) for x in order]


class ResponseStore:
    """The responses folder: <rater>.jsonl per rater; appends are fsynced before they are acknowledged."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._cache: dict[str, list[dict]] = {}

    def hold(self) -> None:
        """Take the folder's writer lock for this process's lifetime: two servers never share one folder."""
        fd = os.open(self.folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise InputError("another study server is writing this responses folder", path=str(self.folder),
                             hint="stop it first, or give this one its own --responses folder") from None
        self._lock_fd = fd

    def release(self) -> None:
        """Give the writer lock back."""
        fd = getattr(self, "_lock_fd", None)
        if fd is not None:
            os.close(fd)
            self._lock_fd = None

    def path(self, rater: str) -> Path:
        """The rater's file (the code is validated, so it is a plain file name)."""
        assert RATER_RE.match(rater)
        return self.folder / f"{rater}.jsonl"

    def answers(self, rater: str) -> list[dict]:
        """The rater's stored answers, in order (read from disk once, then kept)."""
        with self._lock:
            if rater not in self._cache:
                if not self.path(rater).is_file():
                    return []                  # nothing kept for codes that never answered (no memory to exhaust)
                self._cache[rater] = read_answers(self.path(rater))
            return list(self._cache[rater])

    def append(self, rater: str, record: dict, order: list[str]) -> tuple[int, str | None]:
        """Store one answer if it is the rater's next clip: (answers now stored, None) or (stored, refusal)."""
        with self._lock:
            done = self._cache.get(rater)
            if done is None:
                done = self._cache[rater] = read_answers(self.path(rater))
            if record["clip"] in {a["clip"] for a in done}:
                return len(done), "this clip has already been answered"
            if len(done) >= len(order):
                return len(done), "the study is already complete for this rater"
            if record["clip"] != order[len(done)]:
                return len(done), "this is not the rater's current clip"
            rec = {**record, "index": len(done), "received_utc": datetime.now(UTC).isoformat(timespec="milliseconds")}
            line = json.dumps({k: rec[k] for k in ANSWER_FIELDS}, separators=(",", ":")) + "\n"
            fd = os.open(self.path(rater), os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, line.encode("utf-8"))
                os.fsync(fd)
            finally:
                os.close(fd)
            done.append(rec)
            return len(done), None


def read_answers(path: Path) -> list[dict]:
    """Answers of one rater file; a torn last line (a crash mid-write, never acknowledged) is left out."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get("clip"), str) and rec.get("answer") in ("real", "fake"):
            out.append(rec)
    return out


def read_all(folder: str | Path) -> dict[str, list[dict]]:
    """Every rater's answers in a responses folder."""
    folder = Path(folder)
    if not folder.is_dir():
        return {}
    return {p.stem: read_answers(p) for p in sorted(folder.glob("*.jsonl")) if RATER_RE.match(p.stem)}


def trials(manifest: dict, answers: dict[str, list[dict]]) -> list[Trial]:
    """Scorable trials: each answer joined with its clip's condition and utterance (unknown clips left out,
    a clip counted once per rater)."""
    clips = {c["id"]: c for c in manifest["clips"]}
    out = []
    for rater, recs in sorted(answers.items()):
        seen: set[str] = set()
        for r in recs:
            c = clips.get(r["clip"])
            if c is None or r["clip"] in seen:
                continue
            seen.add(r["clip"])
            out.append(Trial(rater, r["clip"], c["condition"], c["utterance"], r["answer"],
                             float(r.get("watched_ms") if r.get("watched_ms") is not None else np.nan),
                             1000.0 * float(c["duration_s"])))
    return out
