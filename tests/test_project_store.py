"""project.toml and store.h5: create, reopen, and refuse damaged or newer files without touching them."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from capture.project import Project
from capture.rig import dyadic_rig
from capture.store import SCHEMA_VERSION, write_array
from geometry.errors import InputError

REPO = Path(__file__).resolve().parents[1]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120)


def test_create_and_reopen_round_trips_the_rig(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig(), name="shoot")
    again = Project.open(tmp_path / "p")
    assert again.name == "shoot"
    assert again.config.rig.camera_names() == p.config.rig.camera_names()
    assert again.config.rig.pairs == [("A_left", "A_centre"), ("A_centre", "A_right"),
                                      ("B_left", "B_centre"), ("B_centre", "B_right")]
    assert float(again.config.rig.frame_rate) == pytest.approx(59.94, abs=1e-3)
    for sub in ("journal", "models", "exports"):
        assert (tmp_path / "p" / sub).is_dir()


def test_create_refuses_an_existing_project(tmp_path):
    Project.create(tmp_path / "p", dyadic_rig())
    with pytest.raises(InputError, match="already exists"):
        Project.create(tmp_path / "p", dyadic_rig())


def test_arrays_keep_units_and_provenance(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    with p.store.transaction() as f:
        write_array(f, "takes/T01/A/pose", np.zeros((5, 6)), units="deg,deg,deg,mm,mm,mm", stage="reconstruct",
                    parameters={"stable": [27, 28]}, inputs={"landmarks": "abc"})
    attrs = p.store.attrs("takes/T01/A/pose")
    assert attrs["units"] == "deg,deg,deg,mm,mm,mm"
    assert attrs["provenance"]["stage"] == "reconstruct"
    assert attrs["provenance"]["parameters"] == {"stable": [27, 28]}
    assert p.store.array("takes/T01/A/pose").shape == (5, 6)


def test_failed_transaction_leaves_store_unchanged(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    before = _digest(p.store.path)
    with pytest.raises(RuntimeError), p.store.transaction() as f:
        f["x"] = np.ones(3)
        raise RuntimeError("boom")
    assert _digest(p.store.path) == before
    assert not p.store.exists("x")


def test_truncated_store_is_refused_and_untouched(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    with p.store.transaction() as f:
        f["big"] = np.arange(100000.0)
    store = tmp_path / "p" / "store.h5"
    data = store.read_bytes()
    store.write_bytes(data[: len(data) // 3])
    before = _digest(store)
    with pytest.raises(InputError, match="damaged or truncated") as e:
        Project.open(tmp_path / "p")
    assert str(store) in str(e.value)
    r = _cli("info", str(tmp_path / "p"))
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and "store.h5" in lines[0] and "Traceback" not in r.stderr
    assert _digest(store) == before


def test_project_toml_syntax_error_is_refused_and_untouched(tmp_path):
    Project.create(tmp_path / "p", dyadic_rig())
    toml = tmp_path / "p" / "project.toml"
    toml.write_text(toml.read_text() + "\n[rig\nbroken = \n")
    before = _digest(toml)
    r = _cli("info", str(tmp_path / "p"))
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and "project.toml" in lines[0] and "Traceback" not in r.stderr
    assert _digest(toml) == before


def test_newer_store_schema_is_refused(tmp_path):
    Project.create(tmp_path / "p", dyadic_rig())
    with h5py.File(tmp_path / "p" / "store.h5", "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(InputError, match="newer version"):
        Project.open(tmp_path / "p")


def test_newer_project_schema_is_refused(tmp_path):
    Project.create(tmp_path / "p", dyadic_rig())
    toml = tmp_path / "p" / "project.toml"
    toml.write_text(toml.read_text().replace("schema_version = 1", "schema_version = 99"))
    with pytest.raises(InputError, match="newer version"):
        Project.open(tmp_path / "p")


def test_not_a_project_folder(tmp_path):
    with pytest.raises(InputError, match="not a project folder"):
        Project.open(tmp_path)
