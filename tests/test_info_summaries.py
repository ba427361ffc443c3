"""`headpose info` from the summaries the stages write (app/jobs/summaries.py): the same numbers as scanning the
store, kept truthful after a manual edit or an utterance change, and a scan (said so) for projects whose stages
ran before summaries were kept."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from app.jobs.calibrate import info_section
from app.jobs.info import pose_stats_scan, summarize
from app.jobs.stage import record_path
from app.jobs.summaries import SUMMARY, scan_stream
from capture.project import Project
from capture.store import STATUS
from capture.utterances import read_table, write_table

sys.path.append(str(Path(__file__).resolve().parents[1] / "bench"))  # after the repo (bench/capture.py)


def _close(a, b, path=""):
    """Nested dicts equal, floats to 1e-9 relative (moments merged per take vs one pass over all frames)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9), path
    else:
        assert a == b, path


def _streams(p: Project) -> dict[str, dict]:
    """Every stream's numbers scanned from the store."""
    out = {}
    for t in p.config.takes:
        for c in p.config.rig.camera_names():
            v = scan_stream(p, f"{t}/{c}")
            if v is not None:
                out[f"{t}/{c}"] = v
    return out


def test_tracked_project_info_equals_the_scan_and_an_edit_is_never_reported_stale(tracked_tiny_demo):
    p = tracked_tiny_demo  # a copy of a real track run: the shards' inodes changed, their commit_seq did not
    info = summarize(Project.open(p.root, read_only=True))
    assert info["summaries"]["track"]["source"] == "summary"
    assert info["summaries"]["track"]["from_summary"] == len(info["tracking"]["streams"]) == 3
    assert info["tracking"]["streams"] == _streams(p)
    take = sorted(p.config.takes)[0]
    key = f"{take}/A_centre"
    before = info["tracking"]["streams"][key]["status_frames"]
    frame = int(np.flatnonzero(p.store.array(f"takes/{key}/status") == STATUS["tracked"])[5])
    p.journal.append("set_points", take=take, camera="A_centre", frame=frame, points=[3], xy=[[50.0, 60.0]],
                     n_points=68, source="corrected")
    pending = summarize(Project.open(p.root, read_only=True))  # read-only: the edit waits in the journal
    assert pending["pending_edits"]["streams"] == [key] and pending["pending_edits"]["records"] == 1
    p.checkpoint()
    after = summarize(Project.open(p.root, read_only=True))
    assert after["tracking"]["streams"] == _streams(p)  # read again, not the summary of before the edit
    assert after["tracking"]["streams"][key]["status_frames"]["corrected"] == before["corrected"] + 1
    assert after["summaries"]["track"]["rescanned"] == [key] and "pending_edits" not in after
    assert after["summaries"]["track"]["source"] == "summary and store"


@pytest.fixture
def scale_project(tmp_path):
    """bench/scale.py's synthetic project (one short take, six cameras, pose, utterances, calibration), with
    the records calibrate, track and reconstruct save."""
    import scale

    scale.build(tmp_path / "p", 0.004, 6)
    return Project.open(tmp_path / "p")


def test_pose_and_calibration_from_summaries_equal_the_scan_and_follow_the_utterance_table(scale_project):
    p = scale_project
    records = {s: record_path(p, s).read_bytes() for s in ("track", "reconstruct", "calibrate")}
    info = summarize(Project.open(p.root, read_only=True))
    assert {k: v["source"] for k, v in info["summaries"].items()} == \
        {"track": "summary", "reconstruct": "summary", "calibrate": "summary"}
    assert info["summaries"]["reconstruct"]["from_summary"] == 2
    _close(info["pose_stats"], pose_stats_scan(p))
    assert set(info["pose_stats"]["A"]) == {"speaker", "listener"}
    assert info["pose_method"] == "stereo"
    _close(info["calibration"], json.loads(json.dumps(info_section(p))))
    assert info["tracking"]["streams"] == _streams(p)
    assert {s: record_path(p, s).read_bytes() for s in records} == records  # info wrote nothing

    rows = read_table(p.store)
    rows[0]["excluded"] = True  # a speaker row left out: both subjects' role frames change
    with p.store.transaction() as f:
        write_table(f, rows)
    again = summarize(Project.open(p.root, read_only=True))
    assert sorted(again["summaries"]["reconstruct"]["rescanned"]) == [f"{t}/{s}" for t in p.config.takes
                                                                      for s in ("A", "B")]
    _close(again["pose_stats"], pose_stats_scan(p))
    assert again["pose_stats"] != info["pose_stats"]


def test_a_project_whose_stages_predate_summaries_is_scanned_and_says_so(scale_project, capsys):
    p = scale_project
    for s in ("track", "reconstruct", "calibrate"):
        path = record_path(p, s)
        data = json.loads(path.read_text())
        data.pop(SUMMARY)
        path.write_text(json.dumps(data))
    info = summarize(Project.open(p.root, read_only=True))
    for s in ("track", "reconstruct", "calibrate"):
        assert info["summaries"][s]["source"] == "store"
        assert "predates stage summaries" in info["summaries"][s]["fell_back"]
    _close(info["pose_stats"], pose_stats_scan(p))
    assert info["tracking"]["streams"] == _streams(p)
    from app.cli import main

    assert main(["info", str(p.root)]) == 0
    out = capsys.readouterr().out
    assert "track: fell back to scanning the store (the track record predates stage summaries)" in out
    assert f"tracking {len(info['tracking']['streams'])} streams" in out
