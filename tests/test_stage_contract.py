"""The stage contract (app/jobs/stage.py) of every stage module: every Settings field read from the stage's
project.toml table (and from its older table name), deep per-subject / per-camera merging,
run(ctx, project, settings) -> Result whose values match an independent reading of what it wrote, load(project)
reading back exactly what run returned and None once an output is gone, the CLI path giving the same result
as the GUI's RunStageCommand, and status() decisive: an input changed makes a stage stale."""

from __future__ import annotations

import dataclasses
import json
import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from app.jobs.stage import LEGACY_TABLES, STAGES, StageResult, StageSettings

NAMES = [s.name for s in STAGES]
# run-time measurements that differ between any two runs, and paths that name each run's own output
VOLATILE = {"seconds", "frames_per_s", "fits_per_s", "fit_seconds", "track_seconds", "decode_seconds",
            "run_dir", "time", "elapsed_s", "epoch_seconds", "seconds_per_epoch", "report"}


def _same(a, b) -> bool:
    """Equal as JSON text (NaN equals NaN here, unlike in ==)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _stable(o):
    """`o` without the VOLATILE keys, at any depth."""
    if isinstance(o, dict):
        return {k: _stable(v) for k, v in o.items() if k not in VOLATILE}
    if isinstance(o, list):
        return [_stable(v) for v in o]
    return o


# -- Settings ---------------------------------------------------------------------------------------

def test_registry_lists_every_stage_module_in_pipeline_order():
    assert NAMES == ["ingest", "calibrate", "track", "reconstruct", "corpus", "train", "evaluate", "report"]
    for s in STAGES:
        mod = s.module
        assert issubclass(mod.Settings, StageSettings) and issubclass(mod.Result, StageResult)
        assert callable(mod.run) and callable(mod.load)
        assert set(s.needs) <= set(NAMES[: NAMES.index(s.name)])  # a stage reads only earlier stages


def _other(value):
    """A value of the same kind as a default, different from it (None where there is no obvious one)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 3
    if isinstance(value, float):
        return value + 0.25
    if isinstance(value, str):
        return value + "-x"
    return None


@pytest.mark.parametrize("name", NAMES)
def test_every_setting_is_read_from_the_stages_own_table(name):
    """Each scalar field set in [stages.<name>] (and, for an older project.toml, under the stage's older
    table name) reaches the Settings; an override beats the table; unknown keys land in `extra`."""
    cls = STAGES[NAMES.index(name)].module.Settings
    defaults = cls()
    table = {f.name: _other(getattr(defaults, f.name)) for f in dataclasses.fields(cls) if f.name != "extra"}
    table = {k: v for k, v in table.items() if v is not None}
    assert table, f"{name} has no scalar setting to test"
    for tname in {name, LEGACY_TABLES.get(name, name)}:
        st = cls.for_project(_Project({tname: {**table, "free_option": 7}}))
        assert {k: getattr(st, k) for k in table} == table, tname
        assert st.extra == {"free_option": 7}
    key, value = next(iter(table.items()))
    st = cls.for_project(_Project({name: table}), **{key: _other(value)})
    assert getattr(st, key) == _other(value)
    both = cls.for_project(_Project({LEGACY_TABLES.get(name, name): table, name: {key: _other(value)}}))
    assert getattr(both, key) == _other(value)  # the stage's own table wins over its older name


class _Config:
    """The part of a project's config Settings.for_project reads."""

    def __init__(self, stages: dict) -> None:
        self.stages = stages


class _Project:
    def __init__(self, stages: dict) -> None:
        self.config = _Config(stages)


@pytest.mark.parametrize("name", NAMES)
def test_for_project_merges_per_subject_tables_deeply(name):
    cls = STAGES[NAMES.index(name)].module.Settings
    table = {"per_subject": {"A": {"x": 1, "y": 1}, "B": {"x": 2}}}
    st = cls.for_project(_Project({cls.TABLE: table}), per_subject={"A": {"x": 3}})
    assert st.extra["per_subject"] == {"A": {"x": 3, "y": 1}, "B": {"x": 2}}  # A overridden, B untouched
    assert table == {"per_subject": {"A": {"x": 1, "y": 1}, "B": {"x": 2}}}  # the project's table is not mutated
    assert cls.for_project(None) == cls()  # standalone: the defaults


def test_reconstruction_and_calibration_tables_merge_per_subject_and_camera():
    from app.jobs import calibrate, reconstruct

    proj = _Project({"reconstruct": {"stable": {"B": [27, 28]}, "reference": {"B": {"take": "T1", "start": 1,
                                                                                       "stop": 11}}},
                     "calibrate": {"excluded": {"A_left": [3]}, "dist_terms": 1}})
    st = reconstruct.Settings.for_project(proj, stable={"A": [30, 31]}, reference={"A": {"take": "T1", "start": 2,
                                                                                       "stop": 12}})
    assert st.stable == {"A": [30, 31], "B": [27, 28]}
    assert st.reference["B"]["start"] == 1 and st.reference["A"]["start"] == 2
    assert st.pca_components == 8 and st.extra == {}
    cal = calibrate.Settings.for_project(proj, excluded={"A_centre": [5]}, stride=None)
    assert cal.excluded == {"A_left": [3], "A_centre": [5]} and cal.stride == 1  # None: no override
    assert cal.options().dist_terms == 1  # a solver option passes through `extra`


# -- run, load, CLI and GUI -------------------------------------------------------------------------

def _calibration_project(root: Path):
    """Two cameras of subject A filming a chequerboard for a few frames (test_calib_fixtures' renderer)."""
    import cv2
    from test_calib_fixtures import COLS, ROWS, SQUARE, H, W, make_rig

    from capture.media import write_video
    from capture.project import MediaRef, Project
    from capture.rig import Board, dyadic_rig

    rig = make_rig(n_frames=8, seed=3, names=("A_left", "A_centre"))
    project = Project.create(root, dyadic_rig(W, H), board=Board(COLS, ROWS, SQUARE))
    for cam in ("A_left", "A_centre"):
        rel = f"media/calibration/{cam}.mkv"
        project.resolve(rel).parent.mkdir(parents=True, exist_ok=True)
        write_video(project.resolve(rel), (cv2.cvtColor(im, cv2.COLOR_GRAY2BGR) for im in rig.images[cam]),
                    fps=Fraction(60000, 1001))
        project.config.calibration_media[cam] = MediaRef(path=rel)
    project.config.stages["calibrate"] = {"workers": 1}
    project.save_config()
    return project


def _reconstruction_project(root: Path):
    """test_recon_job's dyadic project: one take, calibration and projected landmarks for every camera."""
    from test_recon_job import _cameras, _truth

    from capture.calibration_store import save_cameras
    from capture.project import Project, Take
    from capture.rig import dyadic_rig
    from capture.store import write_array

    cams, _ = _cameras()
    truth = _truth(np.random.default_rng(0))
    p = Project.create(root, dyadic_rig())
    p.add_take(Take("T1", frames=60))
    p.save_config()
    with p.store.transaction() as f:
        save_cameras(f, cams)
        for name, cam in cams.items():
            write_array(f, f"/takes/T1/{name}/landmarks", cam.project(truth[name[0]]["world"]).astype(np.float32),
                        units="px", stage="tracking")
    return p


@pytest.fixture(scope="module")
def learning_project(tracked_tiny_demo_base, tmp_path_factory):
    """The tracked tiny demo with tiny corpus and training settings (corpus → train → evaluate → report)."""
    from capture.project import Project

    root = tmp_path_factory.mktemp("contract") / "tiny"
    shutil.copytree(tracked_tiny_demo_base, root)
    p = Project.open(root)
    p.config.stages["corpus"] = {"pose_source": "groundtruth", "test_fraction": 0.45, "val_fraction": 0.5}
    p.config.stages["train"] = {"epochs": 1, "hidden": [8, 8], "window": 29, "pad": True, "batch_size": 16,
                                   "threads": 1, "seed": 0}
    p.config.stages["evaluate"] = {"split": "train", "samples": 2}   # the tiny test split has no speaker
    p.config.stages["report"] = {"split": "train", "samples": 2}
    p.save_config()
    return p


def _case(name: str, tmp_path: Path, request):
    """(project, CLI argv, cli JSON -> comparable, Result -> comparable) for one stage."""
    if name == "ingest":
        from conftest import make_small_project

        p = make_small_project(tmp_path / "small")
        cams = {c: str(p.resolve(r.path)) for c, r in p.take("T01").cameras.items()}
        argv = ["import", str(p.root), "--take", "T02", "--replace", "--json",
                *[f"--camera={c}={f}" for c, f in cams.items()], f"--audio=A={p.resolve('media/T01/A.wav')}"]
        p.config.stages["ingest"] = {"take": "T02", "cameras": cams, "audio": {"A": str(p.resolve("media/T01/A.wav"))},
                                     "replace": True}
        return p, argv, lambda j: j, lambda r: r.to_json()
    if name == "calibrate":
        p = _calibration_project(tmp_path / "calib")
        # the CLI re-solves from the detections the GUI run stored (--resolve): the same solution, half the time
        return p, ["calibrate", str(p.root), "--resolve", "--quiet", "--json"], lambda j: j, lambda r: r.to_json()
    if name == "track":
        from capture.project import Project

        base = request.getfixturevalue("tracked_tiny_demo_base")
        shutil.copytree(base, tmp_path / "tiny")
        p = Project.open(tmp_path / "tiny")
        (p.root / "stages" / "track.json").unlink()  # the fixture's own tracking run: this one starts afresh
        take = sorted(p.config.takes)[0]
        p.config.stages["track"] = {"takes": [take], "cameras": ["A_left"], "stop": 20}
        p.save_config()
        return p, ["track", str(p.root), "--json"], _stable, lambda r: _stable(r.to_json())
    if name == "reconstruct":
        p = _reconstruction_project(tmp_path / "recon")
        return p, ["reconstruct", str(p.root), "--json"], lambda j: j, lambda r: r.to_json()
    p = request.getfixturevalue("learning_project")
    for need in NAMES[NAMES.index("corpus"): NAMES.index(name)]:  # the stages before it, run once
        if STAGES[NAMES.index(need)].module.load(p) is None:
            from app.jobs.base import JobContext
            from app.jobs.stage import execute

            execute(need, JobContext(), p)
    root = str(p.root)
    corpus, run_dir = str(p.root / "exports" / "corpus.h5"), str(p.root / "models" / "runs" / "pipeline-blstm")
    if name == "corpus":
        return p, ["corpus", "export", root, "--force", "--quiet", "--json"], lambda j: j, lambda r: r.to_json()
    if name == "train":
        argv = ["train", corpus, "--model", "blstm", "--subject", "all", "--out", str(tmp_path / "cli-run"),
                "--epochs", "1", "--hidden", "8,8", "--window", "29", "--pad", "--batch-size", "16", "--threads", "1",
                "--seed", "0", "--json"]
        return p, argv, _stable, lambda r: _stable(r.to_json()["summary"])
    if name == "evaluate":
        from learning.evaluate import compact

        argv = ["evaluate", run_dir, "--corpus", corpus, "--split", "train", "--samples", "2", "--json"]
        return p, argv, lambda j: j, lambda r: compact(r.results["pipeline-blstm"])
    argv = ["report", run_dir, "--corpus", corpus, "--split", "train", "--samples", "2",
            "--out", str(tmp_path / "cli-report.html"), "--json"]
    return p, argv, _stable, lambda r: _stable(r.to_json())


def _gui_run(qtbot, name: str, project):
    """The GUI path: RunStageCommand on a JobRunner (worker thread, project lock), the Result it hands back."""
    from app.gui.commands import RunStageCommand
    from app.gui.job_runner import JobRunner

    runner = JobRunner()
    qtbot.addWidget(runner)
    done, failed = [], []
    assert RunStageCommand(name).execute(runner, project, on_done=done.append, on_error=failed.append)
    qtbot.waitUntil(lambda: bool(done or failed), timeout=300_000)
    assert not failed, failed
    return done[0]


def _independent(name: str, project, res) -> None:
    """What the Result says, checked against an independent reading of what the stage wrote."""
    if name == "ingest":
        from capture.project import Project

        take = Project.open(project.root, replay=False).config.takes[res.take]
        assert set(res.video_offsets) == set(take.cameras) and "A" in res.audio_offsets_s
    elif name == "calibrate":
        from capture.calibration_store import load_cameras

        cams = load_cameras(project.store)
        assert set(res.cameras) == {"A_left", "A_centre"}
        for c, v in res.cameras.items():
            assert v["fx"] == pytest.approx(cams[c].K[0, 0]) and v["cy"] == pytest.approx(cams[c].K[1, 2])
            assert v["views_used"] >= 3 and v["rms"] < 1.0
    elif name == "track":
        from capture.store import STATUS

        assert [(s["take"], s["camera"]) for s in res.streams] == [(sorted(project.config.takes)[0], "A_left")]
        s = res.streams[0]
        status = project.store.array(f"takes/{s['take']}/A_left/status")
        assert 0 < s["frames"] <= 20  # take-clock frames [0, 20) where the camera recorded
        assert s["tracked"] == int((status == STATUS["tracked"]).sum()) > 0  # counts over the stream written
    elif name == "reconstruct":
        from test_recon_job import _truth

        truth = _truth(np.random.default_rng(0))
        for subj in ("A", "B"):
            rep = res.takes["T1"][subj]
            pose = project.store.array(f"/takes/T1/{subj}/pose")
            assert rep["frames"]["posed"] == int(np.isfinite(pose).all(1).sum()) > 50
            assert rep["reproj_err_px_mean"] < 0.01  # noiseless projections of the truth
            assert truth[subj]["world"].shape[0] == len(pose)
    elif name == "corpus":
        from learning.corpus_reader import Corpus

        with Corpus(res.corpus) as c:
            assert res.utterances == len(c.utterances) > 0
            assert res.frames == sum(u.frames for u in c.utterances.values())
    elif name == "train":
        assert (Path(res.run_dir) / "config.json").is_file() and res.summary
    elif name == "evaluate":
        assert set(res.results) == {"pipeline-blstm"} and all(Path(f).is_file() for f in res.files.values())
    else:
        assert Path(res.report).is_file() and "pipeline-blstm" in res.runs


def _outputs_gone(name: str, project) -> bool:
    """Hide one output of the stage's record (a file renamed, a dataset or take removed), ask load(), put it
    back where that is cheap; True when load() read None meanwhile."""
    from app.jobs.stage import BY_NAME

    mod = BY_NAME[name].module
    outputs = BY_NAME[name].outputs_of(project, mod.load(project))
    assert outputs, f"{name} names no output"
    first = outputs[0]
    if first.startswith("store:"):
        with project.store.transaction() as f:
            del f[first[6:]]
        return mod.load(project) is None
    if first.startswith("take:"):
        take = project.config.takes.pop(first[5:])
        gone = mod.load(project) is None
        project.config.takes[take.name] = take
        return gone
    path = Path(first) if Path(first).is_absolute() else project.root / first
    path.rename(path.with_suffix(".hidden"))
    gone = mod.load(project) is None
    path.with_suffix(".hidden").rename(path)
    return gone and mod.load(project) is not None


@pytest.mark.parametrize("name", NAMES)
def test_run_load_and_cli_agree(name, tmp_path, request, qtbot, capsys):
    pytest.importorskip("PySide6")
    from app.cli import main
    from app.jobs.stage import status

    project, argv, from_cli, from_result = _case(name, tmp_path, request)
    mod = STAGES[NAMES.index(name)].module
    if name not in ("ingest", "evaluate", "report"):
        assert mod.load(project) is None and status(project, name).state == "not run"
    res = _gui_run(qtbot, name, project)
    assert isinstance(res, mod.Result) and res.to_json() != mod.Result().to_json()
    _independent(name, project, res)
    loaded = mod.load(project)
    assert loaded is not None and _same(loaded.to_json(), res.to_json())  # load() reads back what run() gave
    assert status(project, name).state in ("done", "stale")
    capsys.readouterr()
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert _same(from_cli(out), from_result(res)), f"{name}: CLI and GUI results differ"
    if name in ("ingest", "calibrate", "track", "reconstruct", "corpus"):  # the CLI ran on the project too
        assert _same(mod.load(project).to_json(), out)
    assert _outputs_gone(name, project), f"{name}: load() still answers with an output gone"


def test_a_subject_a_rerun_from_the_gui_keeps_subject_b(tmp_path, qtbot):
    """The Reconstruction panel's re-run overrides subject A's span; B's span and stable points still hold."""
    from app.jobs import reconstruct
    from capture.project import Project

    p = _reconstruction_project(tmp_path / "recon")
    p.config.stages["reconstruct"] = {"reference": {"B": {"take": "T1", "start": 1, "stop": 11}},
                                         "stable": {"B": [27, 28, 29, 30, 39, 42]}}
    p.save_config()
    from app.gui.commands import RunStageCommand
    from app.gui.job_runner import JobRunner

    runner = JobRunner()
    qtbot.addWidget(runner)
    done = []
    cmd = RunStageCommand("reconstruct", overrides={"reference": {"A": {"take": "T1", "start": 2, "stop": 12}},
                                                    "stable": {"A": [27, 28, 29, 30, 36, 45]}})
    assert cmd.execute(runner, p, on_done=done.append)
    qtbot.waitUntil(lambda: bool(done), timeout=60_000)
    subjects = reconstruct.load(p).subjects
    assert (subjects["B"]["reference_span"]["start"], subjects["B"]["reference_span"]["stop"]) == (1, 11)
    assert subjects["B"]["stable_points"] == [27, 28, 29, 30, 39, 42]
    assert subjects["A"]["reference_span"]["start"] == 2 and subjects["A"]["stable_points"] == [27, 28, 29, 30, 36, 45]
    assert Project.open(p.root).config.stages["reconstruct"]["stable"] == {"B": [27, 28, 29, 30, 39, 42]}


# -- status: derived from load(), decisive ------------------------------------------------------------

def _tracked_record(p) -> None:
    """A tracking record for _reconstruction_project's landmarks (as if the stage had tracked them)."""
    from app.jobs import track
    from app.jobs.stage import save_record

    streams = [{"take": "T1", "camera": c} for c in p.config.rig.camera_names()]
    with p.store.transaction() as f:
        from capture.store import write_array

        for s in streams:
            n = len(f[f"/takes/T1/{s['camera']}/landmarks"])
            write_array(f, f"/takes/T1/{s['camera']}/status", np.zeros(n, np.uint8), units="code", stage="track")
    save_record(p, "track", track.Result(streams=streams))


def test_status_turns_stale_when_an_input_changes_and_not_run_when_an_output_goes(tmp_path):
    from app.jobs import reconstruct
    from app.jobs.base import JobContext
    from app.jobs.stage import execute, status
    from capture.store import write_array

    p = _reconstruction_project(tmp_path / "recon")
    _tracked_record(p)
    assert status(p, "reconstruct").state == "not run"
    execute("reconstruct", JobContext(), p)
    assert status(p, "reconstruct").state == "done"
    assert status(p, "track").state == "done"
    # the tracked landmarks of one camera change (a re-track, an edit): reconstruction is stale, and says why
    with p.store.transaction() as f:
        lm = f["/takes/T1/A_left/landmarks"][()]
        write_array(f, "/takes/T1/A_left/landmarks", lm + 0.5, units="px", stage="track")
    st = status(p, "reconstruct")
    assert st.state == "stale" and "tracking" in st.detail, st
    assert "A_left" in status(p, "track").detail  # the stage whose output was rewritten says so
    execute("reconstruct", JobContext(), p)
    assert status(p, "reconstruct").state == "done"
    # an output of its own disappears: load() reads None and the status says what is gone
    with p.store.transaction() as f:
        del f["/takes/T1/B/pose"]
    assert reconstruct.load(p) is None
    st = status(p, "reconstruct")
    assert st.state == "not run" and "takes/T1/B/pose" in st.detail, st


def test_status_running_and_failed_with_the_reason(tmp_path, monkeypatch):
    import os

    from app.jobs.base import JobContext
    from app.jobs.stage import execute, record_path, status
    from geometry.errors import InputError

    p = _reconstruction_project(tmp_path / "recon")
    files = sorted(x.name for x in p.root.rglob("*") if x.is_file())
    p.config.stages["reconstruct"] = {"takes": ["T9"]}
    with pytest.raises(InputError):  # bad input: the caller's one line, and nothing in the project changes
        execute("reconstruct", JobContext(), p)
    assert status(p, "reconstruct").state == "not run"
    assert sorted(x.name for x in p.root.rglob("*") if x.is_file()) == files
    p.config.stages["reconstruct"] = {}

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("app.jobs.reconstruct.triangulate_pass", full_disk)
    with pytest.raises(OSError):
        execute("reconstruct", JobContext(), p)
    st = status(p, "reconstruct")
    assert st.state == "failed" and "No space left on device" in st.detail, st
    monkeypatch.undo()
    marker = record_path(p, "reconstruct", ".running")
    marker.write_text(json.dumps({"pid": os.getpid(), "started": "now"}))
    assert status(p, "reconstruct").state == "running"
    marker.write_text(json.dumps({"pid": 2 ** 22 + 1, "started": "then"}))  # a process that is gone
    st = status(p, "reconstruct")
    assert st.state == "failed" and "interrupted" in st.detail
    marker.unlink()
    execute("reconstruct", JobContext(), p)
    assert status(p, "reconstruct").state == "done"  # a successful run clears the failure


def test_an_isolated_run_in_a_child_process_writes_the_same_record(tmp_path, qtbot):
    """RunStageCommand(isolated=True) (the Training panel's crash isolation): the child runs the same path, the
    parent relays its progress and hands back load(); a failure comes back as its one-line reason."""
    from app.gui.commands import RunStageCommand
    from app.gui.job_runner import JobRunner
    from app.jobs import reconstruct
    from app.jobs.stage import status

    p = _reconstruction_project(tmp_path / "recon")
    runner = JobRunner()
    qtbot.addWidget(runner)
    done, failed, progress = [], [], []
    runner.job_progress.connect(lambda title, f, msg: progress.append(f))
    assert RunStageCommand("reconstruct", isolated=True).execute(runner, p, on_done=done.append,
                                                                on_error=failed.append)
    qtbot.waitUntil(lambda: bool(done or failed), timeout=120_000)
    assert not failed, failed
    assert isinstance(done[0], reconstruct.Result) and done[0].takes["T1"]["A"]["frames"]["posed"] > 50
    assert _same(done[0].to_json(), reconstruct.load(p).to_json()) and progress and max(progress) == 1.0
    done.clear()
    assert RunStageCommand("reconstruct", overrides={"takes": ["T9"]}, isolated=True).execute(
        runner, p, on_done=done.append, on_error=failed.append)
    qtbot.waitUntil(lambda: bool(done or failed), timeout=120_000)
    assert failed and "unknown take 'T9'" in str(failed[0]), failed
    assert status(p, "reconstruct").state == "done"  # refused input changed nothing


def test_the_settings_passed_in_are_the_settings_that_run(tmp_path):
    """No second merge of project.toml below run(): Settings passed in that clear subject A's neutral span
    (reference "auto") run with the automatic span, whatever the project's table says."""
    from app.jobs import reconstruct
    from app.jobs.base import JobContext

    p = _reconstruction_project(tmp_path / "recon")
    p.config.stages["reconstruct"] = {"reference": {"A": {"take": "T1", "start": 2, "stop": 12}}}
    assert reconstruct.Settings.for_project(p).reference["A"]["start"] == 2
    res = reconstruct.run(JobContext(), p, reconstruct.Settings(reference="auto"))
    assert res.subjects["A"]["reference_span"]["auto"] is True
    res = reconstruct.run(JobContext(), p, reconstruct.Settings.for_project(p))
    assert res.subjects["A"]["reference_span"] == {"take": "T1", "start": 2, "stop": 12, "auto": False}
