"""The edit journal: acknowledged edits survive SIGKILL at any moment, and the store still opens."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from capture.journal import Journal
from capture.project import Project
from capture.rig import dyadic_rig
from geometry.errors import InputError

REPO = Path(__file__).resolve().parents[1]

EDITOR = r"""
import sys
from capture.project import Project
p = Project.open(sys.argv[1])
i = 0
while True:
    frame = i % 50
    seq = p.journal.append("set_points", take="T01", camera="A_left", frame=frame, points=[i % 68],
                           xy=[[float(i), float(i) + 0.5]], n_points=68, frames=50)
    print(seq, i, flush=True)          # the acknowledgement: printed only after fsync
    if i % 7 == 6:
        p.checkpoint()                 # store transactions interleaved with edits, so kills land in them too
    i += 1
"""


def test_edit_is_replayed_on_open(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    p.journal.append("set_points", take="T01", camera="A_left", frame=3, points=[5, 6],
                     xy=[[10, 11], [12, 13]], n_points=68, frames=10)
    p.close()
    q = Project.open(tmp_path / "p")
    lm = q.store.array("takes/T01/A_left/landmarks")
    np.testing.assert_array_equal(lm[3, [5, 6]], [[10, 11], [12, 13]])
    assert np.isnan(lm[3, 0]).all()
    assert q.store.array("takes/T01/A_left/point_source")[3, 5] == 7  # corrected


def test_torn_last_line_is_ignored(tmp_path):
    j = Journal(tmp_path)
    j.append("set_points", take="T", camera="c", frame=0, points=[0], xy=[[1, 2]], n_points=1)
    j.close()
    with open(j.path, "a") as fh:
        fh.write('{"seq": 2, "op": "set_points", "args": {"take"')  # crash mid-write
    assert [r["seq"] for r in Journal(tmp_path).records()] == [1]


def test_unknown_edit_kind_is_refused(tmp_path):
    with pytest.raises(InputError):
        Journal(tmp_path).append("format_disk")


@pytest.mark.parametrize("delay_s", [0.4, 0.9])
def test_sigkill_mid_edits_loses_no_acknowledged_edit(tmp_path, delay_s):
    Project.create(tmp_path / "p", dyadic_rig())
    proc = subprocess.Popen([sys.executable, "-c", EDITOR, str(tmp_path / "p")], cwd=REPO,
                            stdout=subprocess.PIPE, text=True)
    acked: list[tuple[int, int]] = []
    start = time.monotonic()
    while time.monotonic() - start < 60:
        line = proc.stdout.readline()
        if not line:
            break
        seq, i = map(int, line.split())
        acked.append((seq, i))
        if len(acked) == 1:
            start_edits = time.monotonic()
        if len(acked) > 5 and time.monotonic() - start_edits > delay_s:
            os.kill(proc.pid, signal.SIGKILL)
            break
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert len(acked) > 5
    q = Project.open(tmp_path / "p")  # the store opens and the journal is replayed
    lm = q.store.array("takes/T01/A_left/landmarks")
    expected = {}
    for _, i in acked:
        expected[(i % 50, i % 68)] = (float(i), float(i) + 0.5)
    for _, i in acked:  # later edits of the same point win; check the last one of each
        frame, point = i % 50, i % 68
        np.testing.assert_array_equal(lm[frame, point], expected[(frame, point)])
    assert q.journal.last_seq >= acked[-1][0]
