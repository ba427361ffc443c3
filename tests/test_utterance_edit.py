"""Utterance curation: journalled edits of in/out points, exclusion and role, replayed into the store, and
the rows the panel calls "included" are exactly those the corpus job takes."""

from __future__ import annotations

import json
from fractions import Fraction

import pytest

from app.jobs.utterance_edit import Filter, UtteranceEditor, counts
from capture.project import Project, Take
from capture.rig import dyadic_rig
from capture.utterances import read_table, write_table
from geometry.errors import InputError

FPS = Fraction(60000, 1001)


def _rows() -> list[dict]:
    rows = [{"id": "T01-n01", "take": "T01", "subject": s, "role": "neutral", "voice": s, "start_frame": 0,
             "end_frame": 30, "neutral": True} for s in ("A", "B")]
    for u in range(6):
        spk = "AB"[u % 2]
        rows.append({"id": f"T01-u{u + 1:02d}", "take": "T01", "subject": spk, "role": "speaker", "voice": spk,
                     "start_frame": 40 + 40 * u, "end_frame": 70 + 40 * u, "transcript": f"word{u} here",
                     "scene": f"{spk}-01-000{u}"})
    rows.append({"id": "T01-c01", "take": "T01", "subject": "B", "role": "chatter", "voice": "B",
                 "start_frame": 290, "end_frame": 300, "transcript": "yeah right", "excluded": True,
                 "excluded_spans": [[290, 300]]})
    return rows


@pytest.fixture
def project(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig(), name="u")
    p.add_take(Take("T01", frames=320))
    with p.store.transaction() as f:
        write_table(f, _rows())
    return p


def _key(r: dict) -> tuple[str, str, str]:
    return r["id"], r["subject"], r["role"]


def test_edits_are_journalled_and_replayed_into_the_store(project):
    orig = {(r["id"], r["subject"]): r for r in read_table(project.store)}
    ed = UtteranceEditor(project)
    s1 = ed.set_in_out("T01-u02", "B", 75, 118)
    s2 = ed.set_excluded("T01-u03", "A", True)
    s3 = ed.set_role("T01-c01", "B", "speaker")
    ed.set_excluded("T01-c01", "B", False)
    assert s1 < s2 < s3 == project.journal.last_seq - 1
    recs = list(project.journal.records())
    assert [r["op"] for r in recs] == ["set_utterance"] * 4
    assert recs[0]["args"] == {"id": "T01-u02", "subject": "B", "changes": {"start_frame": 75, "end_frame": 118}}
    # nothing reached store.h5 yet; a reopen (crash or not) replays the journal into it
    assert read_table(project.store)[3]["start_frame"] == 80
    project.close()
    q = Project.open(project.root)
    rows = {(r["id"], r["subject"]): r for r in read_table(q.store)}
    u2 = rows[("T01-u02", "B")]
    assert (u2["start_frame"], u2["end_frame"]) == (75, 118)
    assert u2["start_s"] == pytest.approx(75 * 1001 / 60000) and u2["end_s"] == pytest.approx(118 * 1001 / 60000)
    assert rows[("T01-u03", "A")]["excluded"] is True
    assert rows[("T01-c01", "B")]["role"] == "speaker" and rows[("T01-c01", "B")]["excluded"] is False
    # untouched rows and columns are kept
    assert rows[("T01-u05", "A")] == orig[("T01-u05", "A")] and len(rows) == len(orig)
    assert u2["transcript"] == "word1 here" and u2["scene"] == "B-01-0001"
    # the in-memory rows the GUI showed equal what a replay wrote
    assert {(r["id"], r["subject"]): r for r in ed.rows} == rows


def test_included_rows_are_the_corpus_jobs_rows(project):
    from app.jobs.corpus import utterance_rows

    ed = UtteranceEditor(project)
    ed.set_excluded("T01-u04", "B", True)
    ed.set_role("T01-c01", "B", "speaker")
    ed.set_excluded("T01-c01", "B", False)
    ed.set_role("T01-u01", "A", "neutral")
    ed.flush()
    view = ed.view_rows()
    mine = {_key(r) for r in view if r["included"]}
    theirs = {_key(r) for r in utterance_rows(project, None)}
    assert mine == theirs
    assert ("T01-c01", "A", "listener") in mine and ("T01-u04", "A", "listener") not in mine
    assert ("T01-u01", "A", "speaker") not in mine
    derived = [r for r in view if r["derived"]]
    assert derived and all(r["role"] == "listener" and r["voice"] != r["subject"] for r in derived)


def test_planned_splits_hold_out_the_same_test_set_for_a_seed(project):
    ed = UtteranceEditor(project)
    a, b = ed.plan_splits(seed=2), UtteranceEditor(project).plan_splits(seed=2)
    assert a == b and set(a) == set(ed.groups())
    view = ed.view_rows(a)
    by_id: dict[str, set] = {}
    for r in view:
        if r["included"]:
            by_id.setdefault(r["id"], set()).add(r["split"])
    assert all(len(s) == 1 for s in by_id.values())  # a speaker row and its listener row share a split
    c = counts(view)
    assert sum(v["utterances"] for v in c.values()) == sum(r["included"] for r in view) == 12
    test = [k for k in c if k[0] == "test"]
    assert test and sum(c[k]["frames"] for k in test) == 2 * 30  # one group of 30 frames, speaker + listener


def test_bad_edits_are_refused_and_not_journalled(project):
    ed = UtteranceEditor(project)
    before = project.journal.last_seq
    with pytest.raises(InputError, match="fewer than 2 frames"):
        ed.set_in_out("T01-u01", "A", 60, 60)
    with pytest.raises(InputError, match="outside take T01"):
        ed.set_in_out("T01-u01", "A", 300, 400)
    with pytest.raises(InputError, match="unknown role"):
        ed.set_role("T01-u01", "A", "narrator")
    with pytest.raises(InputError, match="cannot be edited"):
        ed.set("T01-u01", "A", take="T02")
    with pytest.raises(InputError, match="no utterance T09"):
        ed.set_excluded("T09-u01", "A", True)
    assert project.journal.last_seq == before
    assert ed.rows == read_table(project.store)


def test_replay_skips_an_edit_of_a_row_that_is_gone(project):
    ed = UtteranceEditor(project)
    ed.set_excluded("T01-u01", "A", True)
    ed.set_excluded("T01-u02", "B", True)
    with project.store.transaction() as f:  # the table was re-imported without T01-u01
        write_table(f, [r for r in _rows() if r["id"] != "T01-u01"])
    project.close()
    q = Project.open(project.root)  # opens; the other edit still lands
    rows = {(r["id"], r["subject"]): r for r in read_table(q.store)}
    assert ("T01-u01", "A") not in rows and rows[("T01-u02", "B")]["excluded"] is True


def test_filters(project):
    ed = UtteranceEditor(project)
    view = ed.view_rows(ed.plan_splits(0))
    assert {r["uid"] for r in view if Filter(subject="B", role="speaker").accepts(r)} == {
        "T01-u02-B-speaker", "T01-u04-B-speaker", "T01-u06-B-speaker"}
    assert {r["uid"] for r in view if Filter(subject="B", role="chatter").accepts(r)} == {"T01-c01-B-chatter"}
    assert {r["id"] for r in view if Filter(text="WORD3").accepts(r)} == {"T01-u04"}
    assert not any(r["included"] for r in view if Filter(included=False).accepts(r))
    assert len([r for r in view if Filter(included=False).accepts(r)]) == 3  # 2 neutral + chatter
    test = [r for r in view if Filter(split="test").accepts(r)]
    assert len(test) == 2 and len({r["id"] for r in test}) == 1
    assert json.dumps(Filter().__dict__)  # plain data (the panel remembers it)
