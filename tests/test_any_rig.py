"""Any rig from `headpose new`: subjects and cameras from flags or a rig file, exact rates, one-line refusals;
the tracker's limits follow the rig's rate."""

from __future__ import annotations

import json
from fractions import Fraction

import pytest

from app.cli import main
from capture.project import Project


def _new(tmp_path, capsys, *args: str) -> tuple[int, str, str]:
    rc = main(["new", str(tmp_path / "p"), *args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_one_camera_25fps_rig(tmp_path, capsys):
    rc, out, _ = _new(tmp_path, capsys, "--fps", "25", "--subject", "S1=cam", "--json")
    assert rc == 0 and json.loads(out)["subjects"] == {"S1": ["cam"]}
    rig = Project.open(tmp_path / "p").config.rig
    assert rig.frame_rate == Fraction(25) and not rig.drop_frame
    assert rig.camera_names("S1") == ["cam"] and rig.pairs == []


def test_two_subjects_pairs_default_to_neighbours_and_can_be_given(tmp_path, capsys):
    rc, out, _ = _new(tmp_path, capsys, "--fps", "30000/1001", "--subject", "A=al,ac,ar", "--subject", "B=bl,br",
                      "--pair", "al-ar", "--pair", "bl-br", "--json")
    assert rc == 0
    rig = Project.open(tmp_path / "p").config.rig
    assert rig.fps == "29.97" and rig.frame_rate == Fraction(30000, 1001) and rig.drop_frame
    assert rig.pairs == [("al", "ar"), ("bl", "br")]
    rc, out, _ = _new(tmp_path / "q", capsys, "--subject", "A=l,c,r", "--json")
    assert json.loads(out)["pairs"] == [["l", "c"], ["c", "r"]]


def test_no_subject_keeps_the_thesis_template(tmp_path, capsys):
    assert _new(tmp_path, capsys)[0] == 0
    rig = Project.open(tmp_path / "p").config.rig
    assert rig.fps == "59.94" and rig.frame_rate == Fraction(60000, 1001)
    assert [s.name for s in rig.subjects] == ["A", "B"] and len(rig.cameras) == 6 and len(rig.pairs) == 4


def test_rig_file(tmp_path, capsys):
    path = tmp_path / "rig.toml"
    path.write_text('fps = "50"\n[[subjects]]\nname = "S1"\ncameras = ["a", "b"]\n'
                    '[[subjects]]\nname = "S2"\ncameras = ["c"]\n')
    assert _new(tmp_path, capsys, "--rig", str(path))[0] == 0
    rig = Project.open(tmp_path / "p").config.rig
    assert rig.frame_rate == 50 and rig.camera_names("S2") == ["c"] and rig.pairs == [("a", "b")]


@pytest.mark.parametrize("args, words", [
    (("--subject", "A=a,a"), "named twice"),
    (("--subject", "A=a", "--subject", "B=a"), "named twice"),
    (("--subject", "A=a,b", "--subject", "B=c,d", "--pair", "a-c"), "different subjects"),
    (("--fps", "26", "--subject", "A=a"), "23.976"),  # the refusal lists the rates there are
    (("--fps", "26"), "23.976"),
    (("--subject", "A"), "NAME=CAM"),
    (("--subject", "A=a", "--pair", "a-x"), "not in the rig"),
])
def test_bad_rigs_are_refused_in_one_line(tmp_path, capsys, args, words):
    rc, _, err = _new(tmp_path, capsys, *args)
    assert rc == 1 and words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p" / "project.toml").exists()


@pytest.mark.parametrize("text, words", [
    ('[[subjects]]\nname = "S1"\ncameras = ["a"]\n[[subjects]]\nname = "S2"\ncameras = ["a"]\n', "named twice"),
    ('pairs = [["a", "c"]]\n[[subjects]]\nname = "S1"\ncameras = ["a", "b"]\n'
     '[[subjects]]\nname = "S2"\ncameras = ["c", "d"]\n', "different subjects"),
    ('fps = "120"\n[[subjects]]\nname = "S1"\ncameras = ["a"]\n', "is not supported"),
    ('fps = 59.9\n[[subjects]]\nname = "S1"\ncameras = ["a"]\n', "is not supported"),
])
def test_bad_rig_files_are_refused_in_one_line(tmp_path, capsys, text, words):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    rc, _, err = _new(tmp_path, capsys, "--rig", str(path))
    assert rc == 1 and words in err and str(path) in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p" / "project.toml").exists()


def test_rig_file_rate_as_a_number_or_fraction(tmp_path, capsys):
    path = tmp_path / "rig.toml"
    path.write_text('fps = "24000/1001"\n[[subjects]]\nname = "S1"\ncameras = ["a"]\n')
    assert _new(tmp_path, capsys, "--rig", str(path))[0] == 0
    rig = Project.open(tmp_path / "p").config.rig
    assert rig.fps == "23.976" and rig.frame_rate == Fraction(24000, 1001) and not rig.drop_frame


def test_tracker_limits_follow_the_rate():
    from app.jobs.track import track_options
    from tracking.tracker import TrackOptions

    assert track_options(60000 / 1001) == TrackOptions()  # the thesis rate: today's frame counts exactly
    assert TrackOptions().thresholds.max_uncertain_run == 120  # 2 s at 59.94
    opts = track_options(25)
    assert (opts.detect_every, opts.detect_lost_every, opts.lost_every_other) == (12, 1, 5)
    assert opts.thresholds.max_uncertain_run == 50  # 2 s
    per_s = TrackOptions().thresholds.jump_failed * 60000 / 1001
    assert opts.thresholds.jump_failed == pytest.approx(per_s / 25)
