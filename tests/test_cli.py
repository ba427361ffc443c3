"""The `headpose` command line: discovery, JSON on stdout, usage errors without tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=300)


def test_new_then_info_json(tmp_path):
    r = cli("new", str(tmp_path / "shoot"), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["project"].endswith("shoot")
    r = cli("info", str(tmp_path / "shoot"), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert [s["name"] for s in info["rig"]["subjects"]] == ["A", "B"]
    assert info["rig"]["pairs"][0] == "A_left-A_centre"
    assert info["stages"]["calibrate"] == "not run" and set(info["stages"]) >= {"ingest", "track", "report"}


def test_info_of_small_project_lists_the_take(small_project):
    r = cli("info", str(small_project.root), "--json")
    info = json.loads(r.stdout)
    assert info["takes"]["T01"]["frames"] == 90
    assert info["takes"]["T01"]["cameras"] == ["A_centre", "A_left"]


def test_bad_arguments_are_usage_errors():
    r = cli("info")
    assert r.returncode == 2 and "usage" in r.stderr and "Traceback" not in r.stderr
    r = cli("no-such-command")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    r = cli("demo", "--size", "huge")
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_missing_project_is_one_line_error(tmp_path):
    r = cli("info", str(tmp_path / "nothing"))
    assert r.returncode == 1
    assert r.stderr.count("\n") == 1 and "not a project folder" in r.stderr
