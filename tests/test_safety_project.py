"""Data safety of a project under careless use: names, paths, replacing, project.toml schema, --out, read-only
commands, changed media, truncated audio (issue 19; each test failed before the fix)."""

from __future__ import annotations

import json
import os
import shutil
import tomllib

import numpy as np
import pytest
import tomli_w
from conftest import make_small_project
from safety_fixture import digests, error_lines, make_bad_inputs, run_cli

from capture.project import Project, Take
from capture.textgrid import write_textgrid
from capture.utterance_import import from_textgrid, import_rows
from capture.utterances import read_table
from geometry.errors import InputError


@pytest.fixture
def small(tmp_path):
    """A fresh small project (closed: commands open it themselves)."""
    p = make_small_project(tmp_path / "p")
    p.close()
    return tmp_path / "p"


def _toml(root):
    return tomllib.loads((root / "project.toml").read_text())


def _write_toml(root, data):
    with open(root / "project.toml", "wb") as fh:
        tomli_w.dump(data, fh)


# -- names are names; the project writes only inside itself -------------------------------------------
def test_import_take_with_dotdot_writes_nothing_outside(small):
    victim = small.parent / "elsewhere" / "A_left.mkv"
    victim.parent.mkdir()
    victim.write_bytes(b"precious")
    before = digests(small)
    rc, _, err = run_cli(["import", str(small), "--take", "../../elsewhere", "--copy",
                          "--camera", f"A_left={small}/media/T01/A_left.mkv"])
    assert rc == 1 and "take name '../../elsewhere' is not allowed" in err
    assert victim.read_bytes() == b"precious" and digests(small) == before


@pytest.mark.parametrize("name", ["../x", "/abs", "a/b", "..", "", "a b", "x" * 65, "-x"])
def test_unsafe_names_are_refused(small, name):
    project = Project.open(small)
    with pytest.raises(InputError, match="not allowed"):
        project.add_take(Take(name=name))
    assert "../x" not in _toml(small)["takes"]


def test_inside_refuses_paths_outside_the_project(small):
    project = Project.open(small)
    assert project.inside("media/T01/x.mkv") == (small / "media/T01/x.mkv").resolve()
    for outside in ("../x", "/tmp/x", "media/../../x"):
        with pytest.raises(InputError, match="outside the project"):
            project.inside(outside)


def test_link_never_deletes_an_existing_file(small, tmp_path):
    other = tmp_path / "in" / "A_left.mkv"
    other.parent.mkdir()
    shutil.copy(small / "media/T01/A_left.mkv", other)
    keep = small / "media/T02/A_left.mkv"
    keep.parent.mkdir()
    keep.write_bytes(b"someone's file")
    rc, _, err = run_cli(["import", str(small), "--take", "T02", "--link", "--camera", f"A_left={other}"])
    assert rc == 1 and "already in the project" in err
    assert keep.read_bytes() == b"someone's file"


# -- replacing needs a word -----------------------------------------------------------------------------
def test_reimport_needs_replace_and_changes_nothing_without(small):
    before = digests(small)
    rc, _, err = run_cli(["import", str(small), "--take", "T01", "--copy",
                          "--camera", f"A_left={small}/media/T01/A_left.mkv"])
    assert rc == 1 and "--replace" in err and len(error_lines(err)) == 1
    assert digests(small) == before
    take = _toml(small)["takes"]["T01"]
    assert sorted(take["cameras"]) == ["A_centre", "A_left"] and sorted(take["audio"]) == ["A"]
    rc, _, err = run_cli(["import", str(small), "--take", "T01", "--replace", "--json",
                          "--camera", f"A_left={small}/media/T01/A_left.mkv"])
    assert rc == 0, err
    assert sorted(_toml(small)["takes"]["T01"]["cameras"]) == ["A_left"]


def _seven_rows(project, tmp_path):
    """A take with 7 rows: A speaks twice, B twice, a neutral and a chatter row of each (B: one)."""
    tg = tmp_path / "both.TextGrid"
    write_textgrid(tg, {"A": [(0.0, 0.4, "<neutral>"), (0.5, 0.9, "hello"), (1.0, 1.2, "<x> um")],
                        "B": [(0.0, 0.3, "<neutral>"), (0.4, 0.7, "hi"), (0.8, 1.1, "there"), (1.2, 1.4, "<x> ah")]},
              1.5)
    import_rows(project, from_textgrid(project, tg, "T01"))
    assert len(read_table(project.store)) == 7


def test_textgrid_of_one_subject_replaces_only_that_subject(small, tmp_path):
    project = Project.open(small)
    _seven_rows(project, tmp_path)
    project.close()
    only_a = tmp_path / "a.TextGrid"
    write_textgrid(only_a, {"A": [(0.1, 0.6, "new words")]}, 1.5)
    before = digests(small)
    rc, _, err = run_cli(["utterances", "import", str(small), str(only_a), "--take", "T01"])
    assert rc == 1 and "--replace" in err and digests(small) == before
    rc, _, err = run_cli(["utterances", "import", str(small), str(only_a), "--take", "T01", "--replace"])
    assert rc == 0, err
    rows = read_table(Project.open(small).store)
    assert [r["transcript"] for r in rows if r["subject"] == "A"] == ["new words"]
    b = sorted((r["role"], r["transcript"]) for r in rows if r["subject"] == "B")
    assert b == [("chatter", "ah"), ("neutral", ""), ("speaker", "hi"), ("speaker", "there")]
    assert len({r["id"] for r in rows}) == len(rows) == 5


# -- project.toml is checked at the edge ------------------------------------------------------------------
def _set(data, dotted, value):
    *path, last = dotted.split(".")
    for key in path:
        data = data[int(key)] if key.isdigit() else data[key]
    data[last] = value


BAD_TOML = [
    ("schema_version", "one", "schema_version"),
    ("board.square_mm", "big", "board.square_mm"),
    ("board.inner_cols", 0, "board.inner_cols"),
    ("rig.cameras.0.width", -720, "width"),
    ("rig.cameras.0.height", "tall", "height"),
    ("takes.T01.frames", -1, "takes.T01.frames"),
    ("rig.audio_rate_hz", 0, "audio_rate_hz"),
    ("takes.T01.colour", "red", "unknown key"),
    ("rig.subjects.0.name", "../A", "not allowed"),
]


@pytest.mark.parametrize(("key", "value", "said"), BAD_TOML, ids=[k for k, _, _ in BAD_TOML])
@pytest.mark.parametrize("command", ["info", "calibrate"])
def test_bad_project_toml_is_one_line_naming_the_key(small, key, value, said, command):
    data = _toml(small)
    _set(data, key, value)
    _write_toml(small, data)
    before = digests(small)
    rc, _, err = run_cli([command, str(small)])
    assert rc == 1 and len(error_lines(err)) == 1, err
    assert "project.toml" in err and said in err and "Traceback" not in err
    assert digests(small) == before


def test_empty_project_toml_is_refused(small):
    (small / "project.toml").write_text("")
    rc, _, err = run_cli(["info", str(small)])
    assert rc == 1 and "project.toml is empty" in err


def test_failed_save_leaves_no_temp_file_and_the_old_toml(small, monkeypatch):
    import capture.project as cp

    project = Project.open(small)
    before = (small / "project.toml").read_bytes()

    def broken(data, fh):
        fh.write(b"half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cp.tomli_w, "dump", broken)
    project.config.takes["T02"] = Take(name="T02")
    with pytest.raises(OSError):
        project.save_config()
    assert (small / "project.toml").read_bytes() == before
    assert [p.name for p in small.iterdir() if p.name.endswith(".tmp")] == []


# -- --out never clobbers an input --------------------------------------------------------------------------
def test_out_hard_linked_to_the_input_is_refused_even_with_force(tmp_path):
    d = make_bad_inputs(tmp_path / "in")
    os.link(d / "truth.npz", d / "alias.npz")
    before = digests(d)
    for argv in (["pose-from-shapes", str(d / "truth.npz"), "--out", str(d / "alias.npz"), "--force"],
                 ["evaluate", "--truth", str(d / "truth.npz"), "--pred", str(d / "truth.npz"),
                  "--out", str(d / "alias.npz"), "--force"],
                 ["align", str(d / "good.wav"), str(d / "transcript.lab"), "--out", str(d / "transcript.lab"),
                  "--force"]):
        rc, _, err = run_cli(argv)
        assert rc == 1 and "is also an input" in err, (argv, err)
    assert digests(d) == before


def test_existing_out_needs_force(tmp_path):
    d = make_bad_inputs(tmp_path / "in")
    out = d / "rates.json"
    np.savez(d / "shapes.npz", shapes=np.random.default_rng(0).normal(0, 30, (40, 68, 3)))
    (d / "pose.npz").write_bytes(b"an older result")
    rc, _, err = run_cli(["pose-from-shapes", str(d / "shapes.npz"), "--out", str(d / "pose.npz")])
    assert rc == 1 and "--force" in err and (d / "pose.npz").read_bytes() == b"an older result"
    rc, _, err = run_cli(["pose-from-shapes", str(d / "shapes.npz"), "--out", str(d / "pose.npz"), "--force"])
    assert rc == 0, err
    with np.load(d / "pose.npz") as z:
        assert z["rotation"].shape == (40, 3)
    assert not out.exists()


# -- read-only commands never write; track refuses changed media; truncated audio is reported --------------
def test_info_never_writes_the_store_even_with_a_journal_naming_an_unknown_take(small):
    from capture.journal import Journal

    j = Journal(small / "journal")
    j.append("set_exclusion", take="T99", start=0, stop=5, reason="x", excluded=True)
    j.close()
    before = digests(small)
    mtime = os.stat(small / "store.h5").st_mtime_ns
    rc, out, err = run_cli(["info", str(small), "--json"])
    assert rc == 0, err and json.loads(out)["takes"]
    assert digests(small) == before and os.stat(small / "store.h5").st_mtime_ns == mtime


def test_gui_screenshot_never_writes_the_project(small, tmp_path):
    pytest.importorskip("PySide6")
    from capture.journal import Journal

    j = Journal(small / "journal")
    j.append("set_exclusion", take="T01", start=0, stop=5, reason="pending", excluded=True)  # not yet replayed
    j.close()
    before = digests(small)
    rc, _, err = run_cli(["gui", str(small), "--screenshot", str(tmp_path / "shot.png")])
    assert rc == 0, err and (tmp_path / "shot.png").stat().st_size > 0
    assert digests(small) == before


def test_track_refuses_changed_media_with_the_relink_hint(small):
    video = small / "media/T01/A_left.mkv"
    rc, _, err = run_cli(["import", str(small), "--take", "T01", "--replace", "--json", "--camera", f"A_left={video}"])
    assert rc == 0, err  # imported: size and fingerprint recorded
    data = bytearray(video.read_bytes())
    data[len(data) // 2] ^= 0xFF
    video.write_bytes(bytes(data))
    rc, _, err = run_cli(["track", str(small)])
    assert rc == 1 and len(error_lines(err)) == 1
    assert "changed media of T01/A_left" in err and "headpose relink" in err


def test_truncated_wav_is_reported_by_import_and_features(small, tmp_path):
    d = make_bad_inputs(tmp_path / "in")
    rc, out, err = run_cli(["import", str(small), "--take", "T02", "--json", "--audio", f"A={d}/truncated.wav",
                            "--camera", f"A_left={small}/media/T01/A_left.mkv"])
    assert rc == 0, err
    assert any("truncated" in w for w in json.loads(out)["warnings"])
    rc, out, err = run_cli(["features", str(d / "truncated.wav"), "--out", str(tmp_path / "f.npy")])
    assert rc == 0 and "truncated" in err
    rc, out, err = run_cli(["features", str(d / "good.wav"), "--out", str(tmp_path / "g.npy")])
    assert rc == 0 and "truncated" not in err


def test_journal_record_with_bad_fields_is_one_line(small):
    from capture.journal import Journal

    j = Journal(small / "journal")
    j.append("set_points", take="T01")  # a record whose fields the applier cannot use
    j.close()
    before = digests(small)
    rc, _, err = run_cli(["reconstruct", str(small)])
    assert rc == 1 and len(error_lines(err)) == 1 and "journal record has bad fields" in err, err
    assert digests(small) == before
