"""Every command over a table of bad inputs: exit 1 or 2, one line on stderr, no traceback, no file changed.

Bad inputs: missing, empty, truncated, wrong type, NaN, out of range, wrong shape, a folder for a file, a
read-only folder (/proc: read-only even for root), and an --out that is one of the inputs. Runs in-process
through app.cli.main; the small project of tests/conftest.py is hashed (sha256 of every file) before and
after each row, together with the folder of bad inputs.
"""

from __future__ import annotations

import argparse
import re
import shlex

import pytest
from conftest import make_small_project
from safety_fixture import digests, error_lines, make_bad_inputs, run_cli

from app.cli import build_parser

# {P}: the small project, {D}: the folder of bad inputs; "ROW => REGEX": the one error line must match REGEX
# (so a range check is proven by its own message, not by an earlier error about another argument).
GUI = "gui"
TABLE: dict[str, list[str]] = {
    "aam build": [
        "--images '{D}/none*.png' --landmarks '{D}/none*.pts' --out {D}/m.h5",
        "--images '{D}/*.png' --landmarks '{D}/*.pts' --out {D}/m.h5 --levels 0 => --levels",
        "--images '{D}/*.png' --landmarks '{D}/*.pts' --out {D}/m.h5 --ref-width nan => --ref-width",
        "--images '{D}/*.png' --landmarks '{D}/*.pts' --out {D}/text.txt => already exists",
        "--images '{D}/*.png' --landmarks '{D}/far.pts' --out {D}/m.h5 => beyond",
    ],
    "aam fit": [
        "--model {D}/missing.h5 --images '{D}/*.png' --init '{D}/none*.pts'",
        "--model {D}/folder --images '{D}/*.png' --init '{D}/none*.pts'",
        "--model {D}/text.h5 --images '{D}/*.png' --init '{D}/none*.pts'",
        "--model {D}/text.h5 --images '{D}/*.png' --init '{D}/none*.pts' --iters -2 => --iters",
        "--model {D}/text.h5 --images '{D}/*.png' --init '{D}/far.pts' => beyond",
    ],
    "animate": [
        "{D}/missing.npz --out {D}/a.mp4 => no such motion file",
        "{D}/text.txt --out {D}/a.mp4 => not a readable .npz",
        "{D}/prednan.npz --out {D}/a.mp4 --fps 25 => NaN",
        "{D}/truth.npz --out {D}/a.mp4 => frame rate",
        "{D}/truth.npz --out {D}/a.mp4 --fps 0 => --fps",
        "{D}/truth.npz --out {D}/a.avi --fps 25 => .mp4",
        "{D}/truth.npz --out {D}/truth.npz --fps 25 => also an input",
        "{D}/truth.npz --out {D}/a.mp4 --fps 25 --mesh {D}/text.txt => mesh",
        "{D}/folder --out {D}/a.mp4",
    ],
    "annotate import": [
        "{P} --take T01 --camera A_left --landmarks '{D}/none*.pts'",
        "{P} --take Nope --camera A_left --landmarks '{D}/far.pts'",
        "{P} --take T01 --camera A_left --landmarks '{D}/far.pts' => beyond|frame",
        "{P} --take T01 --camera A_left --landmarks '{D}/huge_0005.pts' => beyond",
        "{D}/folder --take T01 --camera A_left --landmarks '{D}/far.pts'",
    ],
    "annotate auto": [
        "{P} --take T01 --camera A_left --frames 0 => --frames",
        "{P} --take T01 --camera Nope --frames 4",
        "{D}/missing --take T01 --camera A_left --frames 4",
    ],
    "annotate accept": ["{P} --take T01 --camera Nope", "{D}/missing --take T01 --camera A_left"],
    "export landmarks": [
        "{P} --take Nope --camera A_left --out {D}/l.npz",
        "{P} --take T01 --camera Nope --out {D}/l.npz",
        "{P} --take T01 --camera A_left --out {D}/l.txt => npz|csv",
        "{P} --take T01 --camera A_left --out {D}/empty.csv => exists",
        "{D}/folder --take T01 --camera A_left --out {D}/l.npz",
    ],
    "landmarks detect": [
        "--images '{D}/none*.png' --out {D}/lm",
        "--images '{D}/*.png' --out {D}/text.txt",
    ],
    "align": [
        "{D}/missing.wav {D}/transcript.lab --out {D}/a.TextGrid",
        "{D}/empty.wav {D}/transcript.lab --out {D}/a.TextGrid",
        "{D}/folder {D}/transcript.lab --out {D}/a.TextGrid",
        "{D}/good.wav {D}/transcript.lab --out {D}/good.wav => also an input",
        "{D}/good.wav {D}/long.lab --out {D}/a.TextGrid => 20000 words",
    ],
    "calibrate": [
        "{P} --stride 0 => --stride",
        "{P} --workers -1 => --workers",
        "{P} --import {D}/notyaml.yaml",
        "{P} --import {D}/text.txt",
        "{P} --import {D}/missing.yaml",
        "--camera X={D}/folder --board 9x6 --square big => --square",
        "--camera X={D}/folder --board 1x6 --square 20 => 2 x 2",
        "--camera X={D}/good.wav --board 9x6 --square 20 --out {D}/good.wav => also an input",
        "{D}/folder",
    ],
    "corpus export": [
        "{D}/folder",
        "{P} --out {P}/store.h5 => also an input|manages it",
        "{P} --seed x => --seed",
        "{P} --out {P}/media/T01/A.wav --force => manages it",
        "{P} --out {P}/journal/corpus.h5 --force => manages it",
        "{P} --out {P}/project.toml --force => manages it",
    ],
    "corpus info": ["{D}/missing.h5", "{D}/empty.h5", "{D}/text.h5", "{D}/folder", "{P}/store.h5 => not a corpus"],
    "corpus correlate": ["{D}/missing.h5", "{D}/text.h5", "{D}/folder"],
    "text parse": [],
    "text streams": ["{D}/missing.h5", "{D}/text.h5", "{D}/folder"],
    "text vocab": ["{D}/missing.h5 --out {D}/m.png", "{D}/text.h5 --out {D}/m.png", "{D}/folder --out {D}/m.png"],
    "demo": ["--size huge", "--seed x", "--motion {D}/missing.npz", "--out {P}"],
    "evaluate": [
        "--truth {D}/truth.npz --pred {D}/prednan.npz",
        "--truth {D}/truth.npz --pred {D}/predstr.npz => not real numbers",
        "--truth {D}/truth.npz --pred {D}/predcomplex.npz => not real numbers",
        "--truth {D}/truth.npz --pred {D}/pred1.npz",
        "--truth {D}/truth.npz --pred {D}/pred50.npz",
        "--truth {D}/truth.npz --pred {D}/truth.npz --fps 0 => --fps",
        "--truth {D}/truth.npz --pred {D}/truth.npz --fps nan => --fps",
        "--truth {D}/truth.npz --pred {D}/truth.npz --out {D}/truth.npz => also an input",
        "--truth {D}/missing.npz --pred {D}/truth.npz",
        "--truth {D}/empty.npz --pred {D}/truth.npz",
        "{D}/folder",
    ],
    "features": [
        "{D}/missing.wav --out {D}/f.npy",
        "{D}/empty.wav --out {D}/f.npy",
        "{D}/folder --out {D}/f.npy",
        "{D}/good.wav --out {D}/f.npy --frames 1e11 => --frames",
        "{D}/good.wav --out {D}/f.npy --frames 0 => --frames",
        "{D}/good.wav --out {D}/good.wav => also an input|\\.npy",
        "{D}/good.wav --out /proc/headpose-features.npy",
        "{D}/good.wav --out {D}/old => already exists",
        "{D}/good.wav --out {D}/f.txt => \\.npy",
        "learn {D}/missing.h5 --network dft --out {D}/fe",
        "learn {D}/text.h5 --network dft --out {D}/fe",
        "{D}/good.wav --kind learned:{D}/folder --out {D}/f.npy => best.pt",
    ],
    GUI: [
        "--panel Nope --screenshot {D}/x.png => no such panel",
        "{D}/missing --screenshot {D}/x.png => not a project",
        "{P} --screenshot {D}/nofolder/x.png",
        "{P} --screenshot {P}/project.toml => --screenshot",
        "{P} --screenshot {P}/store.h5 => --screenshot",
        "{P} --screenshot {P}/media/T01/A.wav => --screenshot",
        "{P} --screenshot {D}/face.png => already exists",
        "{P} --screenshot {D}/x.txt => PNG",
    ],
    "import": [
        "{P} --take ../../elsewhere --camera A_left={P}/media/T01/A_left.mkv --copy => not allowed",
        "{P} --take /tmp/abs --camera A_left={P}/media/T01/A_left.mkv --link => not allowed",
        "{P} --take T01 --camera A_left={P}/media/T01/A_left.mkv => --replace",
        "{P} --take T02 --camera Nope={P}/media/T01/A_left.mkv",
        "{P} --take T02 --camera A_left={D}/text.txt",
        "{P} --take T02 --camera A_left={D}/folder",
        "{P} --take T02 --camera A_left={D}/missing.mkv",
        "{P} --take T02 --camera A_left={P}/media/T01/A_left.mkv --audio A={D}/empty.wav",
        "{D}/folder --take T02 --camera A_left={P}/media/T01/A_left.mkv",
    ],
    "info": ["{D}/folder", "{D}/missing", "{D}/text.txt"],
    "migrate": ["{D}/folder => not a project", "{D}/missing => not a project"],
    "new": ["{P} => already exists", "{D}/newproject --fps 12 => frame rate", "/proc/headpose-new-project"],
    "pose-from-landmarks": [
        "{D}/empty.npz --focal-px 500 --out {D}/o.npz => cannot read",
        "{D}/text.txt --focal-px 500 --out {D}/o.npz",
        "{D}/truth.npz --focal-px 500 --out {D}/o.npz => no 'landmarks_px'",
        "{D}/truth.npz --focal-px 500 --out {D}/truth.npz => also an input",
        "{D}/truth.npz --focal-px nan --out {D}/o.npz => --focal-px",
        "{D}/truth.npz --out {D}/o.npz => --camera",
        "{D}/folder --focal-px 500 --out {D}/o.npz",
    ],
    "pose-from-shapes": [
        "{D}/empty.npz --out {D}/o.npz => cannot read",
        "{D}/text.txt --out {D}/o.npz",
        "{D}/shapes2d.npz --out {D}/o.npz",
        "{D}/truth.npz --out {D}/truth.npz => also an input",
        "{D}/truth.npz --out {D}/truth --force => also an input",
        "{D}/truth.npz --out {D}/o.npz --reference-frames 0 => --reference-frames",
        "{D}/folder --out {D}/o.npz",
    ],
    "predict": [
        "{D}/folder {D}/good.wav --out {D}/p.npz",
        "{D}/missing {D}/good.wav --out {D}/p.npz",
    ],
    "record": [
        "{P} --take T01 --camera A_left=lavfi:testsrc2 => already exists",
        "{P} --take T09 --camera Nope=lavfi:testsrc2",
        "{P} --take T09 --camera A_left=nodevice => KIND:ADDRESS",
        "{P} --take T09 --camera A_left=v4l2:/dev/video99 => video99",
        "{P} --take T09 --camera A_left=file:{D}/missing.mkv => missing.mkv",
        "{P} --take T09 --audio Nope=lavfi:sine => unknown subject",
        "{P} --take T09 --camera A_left=lavfi:testsrc2 --duration nan => --duration",
        "{P} --take T09 => at least one",
        "{P} --take ../x --camera A_left=lavfi:testsrc2 => not allowed",
        "{D}/folder --take T09 --camera A_left=lavfi:testsrc2",
        "--take T09 => PROJECT",
    ],
    "session": [
        "{P} --take T09 --script {D}/missing.csv => --script",
        "{P} --take T09 --script {D}/text.txt --no-devices => .csv or .toml",
        "{P} --take T09 --script {D}/empty.csv --no-devices => no lines",
        "{P} --take T09 --script {D}/empty.csv => --camera",
        "{P} --take T01 --from-log {D}/text.txt => no line|timecode",
        "{D}/folder --take T09 --script {D}/empty.csv",
    ],
    "reconstruct": ["{P} --smooth-hz -1 => --smooth-hz", "{P} --take Nope", "{D}/folder"],
    "relink": [
        "{P} {D}/text.txt --take T01 --stream A_left --force => text.txt",
        "{P} {D}/missing.mkv --take T01 --stream A_left",
        "{P} {D}/folder --take T01 --stream A_left",
        "{P} {P}/media/T01/A.wav --take T01 --stream Nope",
        "{P} {D}/slow.wav --take T01 --stream A --force => 1 Hz",
    ],
    "report": [
        "{D}/folder --out {D}/r.html",
        "{D}/folder --out {D}/text.txt => already exists",
        "{D}/folder --out {D}/r.html --samples 0 => --samples",
    ],
    "study score": [
        "--hit-rate 1.5 --false-alarm-rate 0.2 => --hit-rate",
        "--hit-rate nan --false-alarm-rate 0.2 => --hit-rate",
        "--hit-rate 0.8 --false-alarm-rate 0.2 --n-signal 10 --n-noise -5 => --n-noise",
        "{D}/text.txt",
        "{D}/missing.csv",
        "{D}/empty.csv",
        "{D}/folder => not a study folder",
        "{D}/folder --bootstrap -1 => --bootstrap",
    ],
    "study serve": [
        "{D}/folder => not a study folder",
        "{D}/missing => not a study folder",
        "{D}/folder --port 70000 => --port",
        "{D}/folder --token abc => --token",
    ],
    "study build": [
        "--corpus {D}/text.h5 --run {D}/folder --out {D}/s",
        "--corpus {D}/missing.h5 --run {D}/folder --out {D}/s => --corpus",
        "--corpus {D}/text.h5 --run {D}/folder --out {D}/s --clips 0 => --clips",
        "--corpus {D}/text.h5 --run {D}/folder --out {D}/s --seconds nan => --seconds",
        "--corpus {D}/text.h5 --run {D}/folder --out {D}/s --size 10x10 => --size",
        "--corpus {D}/text.h5 --out {D}/s => --run",
        "--real {D}/text.txt --fake {D}/transcript.lab --out {D}/s.json --repeats 1000000000 => --repeats",
        "--real {D}/missing.mp4 --fake {D}/text.txt --out {D}/s.json",
        "--real {D}/text.txt --fake {D}/transcript.lab --out {D}/text.txt => also an input",
        "--real {D}/text.txt --fake {D}/transcript.lab --out {D}/s.json --repeats 0 => --repeats",
    ],
    "track": ["{P} --workers 0 => --workers", "{P}", "{P} --take Nope", "{D}/folder"],
    "train": [
        "{D}/text.h5 --model blstm --out {D}/run",
        "{D}/missing.h5 --model blstm --out {D}/run",
        "{D}/text.h5 --model blstm --out {D}/run --lr -1 => --lr",
        "{D}/text.h5 --model blstm --out {D}/run --dropout 2 => --dropout",
        "{D}/text.h5 --model blstm --out {D}/run --epochs 0 => --epochs",
        "{D}/text.h5 --model blstm --out {D}/text.txt => is a file",
        "{D}/text.h5 --model blstm --out {D}/run --device cuda => cuda|text.h5",
    ],
    "utterances import": [
        "{P} {D}/text.txt --take T01",
        "{P} {D}/missing.TextGrid --take T01",
        "{P} {D}/empty.TextGrid --take T01",
        "{P} {D}/folder --take T01",
        "{P} {D}/empty.csv --offset-s nan => --offset-s",
        "{P} {D}/empty.TextGrid => --take",
        "{P} {D}/nan.csv => not finite",
        "{P} {D}/inf.csv => not finite",
        "{P} {D}/1e308.csv => not finite",
        "{P} {D}/dense.TextGrid --take T01 => labelled intervals",
    ],
    "utterances list": ["{D}/folder", "{D}/missing"],
}


def command_paths(parser: argparse.ArgumentParser, prefix: str = "") -> list[str]:
    """Every command and nested sub-command of the CLI ('aam build', 'info', ...)."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                path = f"{prefix} {name}".strip()
                nested = command_paths(sub, path)
                out += nested or [path]
    return out


def test_the_table_covers_every_command():
    assert sorted(command_paths(build_parser())) == sorted(TABLE)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """The small project and the folder of bad inputs (shared by the rows; every row must leave them as they were)."""
    base = tmp_path_factory.mktemp("safety")
    project = make_small_project(base / "p")
    project.close()
    return base / "p", make_bad_inputs(base / "inputs")


ROWS = [pytest.param(cmd, row, id=f"{cmd}: {row}") for cmd, rows in TABLE.items() for row in rows]


@pytest.mark.parametrize(("command", "row"), ROWS)
def test_bad_input_is_one_line_and_changes_nothing(world, command, row, monkeypatch):
    project, inputs = world
    monkeypatch.setenv("QT_QPA_PLATFORM", "offscreen")
    row, _, expected = row.partition(" => ")
    argv = command.split() + shlex.split(row.format(P=project, D=inputs))
    before = digests(project, inputs)
    rc, _, err = run_cli(argv)
    lines = error_lines(err)
    assert rc in (1, 2), (rc, err)
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert "internal error" not in lines[0], lines[0]
    assert re.search(expected, lines[0]), (expected, lines[0])  # the right complaint, not an earlier one
    assert digests(project, inputs) == before
