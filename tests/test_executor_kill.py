"""kill -9 of `track --workers 2` and of `track --scheduler local:2`: no worker survives 10 s later."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest
from safety_fixture import alive, cli_process

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc and PR_SET_PDEATHSIG")


def _descendants(pid: int) -> list[int]:
    """Every live process below `pid` (children, grandchildren...), from /proc."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] != "Z":
                parents[int(d.name)] = int(fields[1])
    out, frontier = [], [pid]
    while frontier:
        kids = [c for c, p in parents.items() if p in frontier]
        out += kids
        frontier = kids
    return out


def _kill_and_check(args: list[str], expect: int, start_s: float) -> None:
    """Start `headpose ARGS`, wait for `expect` descendants, kill -9 it, and check all of them die in 10 s."""
    proc = cli_process(*args)
    seen: list[int] = []
    try:
        deadline = time.monotonic() + start_s
        while len(seen) < expect and time.monotonic() < deadline and proc.poll() is None:
            seen = _descendants(proc.pid)
            time.sleep(0.1)
        assert len(seen) >= expect, f"the run never started its workers: {proc.communicate()[1][-500:]}"
        seen = _descendants(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        time.sleep(10)
        assert not [w for w in seen if alive(w)]
    finally:
        for w in seen:
            if alive(w):
                os.kill(w, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


CAMERAS = ["--camera", "A_left", "--camera", "A_centre", "--camera", "A_right"]  # the fixture's models


def test_kill_9_of_track_workers_leaves_no_worker(tracked_tiny_demo):
    _kill_and_check(["track", str(tracked_tiny_demo.root), "--workers", "2", *CAMERAS], 2, 120)


def test_kill_9_of_track_on_a_local_dask_cluster_leaves_no_worker(tracked_tiny_demo):
    pytest.importorskip("dask.distributed")
    # the nannies live in the track process; its two worker processes below it
    _kill_and_check(["track", str(tracked_tiny_demo.root), "--scheduler", "local:2", *CAMERAS], 2, 180)
