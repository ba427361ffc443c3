"""Utterance in/out points from TextGrids and CSV: rows, roles, exclusions, and refusals that change nothing."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from capture.project import Project, Take
from capture.rig import dyadic_rig
from capture.textgrid import write_textgrid
from capture.utterance_import import from_csv, from_textgrid, import_rows
from capture.utterances import listener_rows, read_table
from geometry.errors import InputError

REPO = Path(__file__).resolve().parents[1]
FPS = 60000 / 1001


@pytest.fixture
def project(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    p.add_take(Take(name="T01", frames=int(20 * FPS), scene="A-01-0184"))
    return p


def test_textgrid_tiers_per_subject(project, tmp_path):
    tg = tmp_path / "T01.TextGrid"
    write_textgrid(tg, {"A utterances": [(0.0, 0.5, "<neutral>"), (0.5, 1.0, ""), (1.0, 3.2, "hello there"),
                                         (3.2, 8.0, ""), (8.0, 10.5, "how are you")],
                        "B": [(0.0, 3.5, ""), (3.5, 7.0, "fine thanks"), (7.0, 7.5, "<x> um"), (7.5, 20.0, "")],
                        "notes": [(0.0, 20.0, "ignored")]}, 20.0)
    rows = import_rows(project, from_textgrid(project, tg, "T01"))
    table = read_table(project.store)
    assert [r["id"] for r in table] == ["T01-u01", "T01-u02", "T01-u03", "T01-u04", "T01-u05"]
    a = [r for r in table if r["subject"] == "A"]
    assert a[0]["neutral"] and a[0]["role"] == "neutral"
    assert a[1]["transcript"] == "hello there" and a[1]["start_frame"] == round(1.0 * FPS)
    assert a[1]["end_frame"] == round(3.2 * FPS) and a[1]["scene"] == "A-01-0184"
    um = [r for r in table if r["transcript"] == "um"][0]
    assert um["excluded"] and um["role"] == "chatter"
    listeners = listener_rows(table, ["A", "B"])
    assert {(r["subject"], r["transcript"]) for r in listeners} == {
        ("B", "hello there"), ("B", "how are you"), ("A", "fine thanks")}
    assert len(rows) == 5


def test_csv_with_frames_and_offset(project, tmp_path):
    f = tmp_path / "u.csv"
    f.write_text("take,subject,start_frame,end_frame,transcript,role,excluded\n"
                 "T01,A,60,240,first one,,\nT01,B,300,420,second,,\nT01,A,500,520,cough,,yes\n")
    import_rows(project, from_csv(project, f, offset_s=1.0))
    table = read_table(project.store)
    assert table[0]["start_frame"] == 60 + round(FPS) and table[2]["excluded"]


@pytest.mark.parametrize("bad", ["overlap", "unknown_subject", "outside", "broken_textgrid", "no_tier"])
def test_bad_annotations_are_refused_and_nothing_changes(project, tmp_path, bad):
    tg = tmp_path / "bad.TextGrid"
    tiers = {"A": [(1.0, 3.0, "one")], "B": [(4.0, 5.0, "two")]}
    if bad == "overlap":
        tiers = {"A": [(1.0, 3.0, "one"), (3.0, 4.0, "")], "A utts": [(2.0, 3.5, "two")]}
    elif bad == "unknown_subject":
        f = tmp_path / "u.csv"
        f.write_text("take,subject,start_s,end_s,transcript\nT01,Z,1,2,who\n")
    elif bad == "outside":
        tiers = {"A": [(1.0, 3.0, "one")], "B": [(19.0, 25.0, "too late")]}
    elif bad == "no_tier":
        tiers = {"words": [(0.0, 1.0, "x")]}
    if bad == "broken_textgrid":
        tg.write_text("File type = \"ooTextFile\"\nObject class = \"TextGrid\"\nxmin = 0\nxmax = ")
    else:
        write_textgrid(tg, tiers, 25.0)
    before = hashlib.sha256((project.root / "store.h5").read_bytes()).hexdigest()
    with pytest.raises(InputError) as e:
        rows = from_csv(project, tmp_path / "u.csv") if bad == "unknown_subject" else \
            from_textgrid(project, tg, "T01")
        import_rows(project, rows)
    assert ("u.csv" if bad == "unknown_subject" else "bad.TextGrid") in str(e.value)
    assert hashlib.sha256((project.root / "store.h5").read_bytes()).hexdigest() == before


def test_cli_import_and_list(project, tmp_path):
    tg = tmp_path / "T01.TextGrid"
    write_textgrid(tg, {"A": [(1.0, 2.0, "yes")], "B": [(2.5, 3.0, "no")]}, 20.0)
    r = subprocess.run([sys.executable, "-m", "app.cli", "utterances", "import", str(project.root), str(tg),
                        "--take", "T01", "--json"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["imported"] == 2
    r = subprocess.run([sys.executable, "-m", "app.cli", "utterances", "list", str(project.root), "--json"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert [u["transcript"] for u in json.loads(r.stdout)["utterances"]] == ["yes", "no"]
