"""The stage contract (app/jobs/stage.py) of every stage module: Settings defaults and deep per-subject /
per-camera merging, run(ctx, project, settings) -> Result, load(project) reading back exactly what run
returned, and the CLI path giving the same result as the GUI's RunStageCommand."""

from __future__ import annotations

import dataclasses
import json
import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from app.jobs.stage import STAGES, StageResult, StageSettings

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


@pytest.mark.parametrize("name", NAMES)
def test_settings_defaults_are_dataclass_fields(name):
    cls = STAGES[NAMES.index(name)].module.Settings
    st = cls()
    fields = {f.name: f for f in dataclasses.fields(cls)}
    assert "extra" in fields and len(fields) > 1
    for f in fields.values():
        want = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        assert getattr(st, f.name) == want
    assert cls.TABLE, "every stage names its project.toml table"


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

    proj = _Project({"reconstruction": {"stable": {"B": [27, 28]}, "reference": {"B": {"take": "T1", "start": 1,
                                                                                          "stop": 11}}},
                     "calibration": {"excluded": {"A_left": [3]}, "dist_terms": 1}})
    st = reconstruct.Settings.for_project(proj, stable={"A": [30, 31]}, reference={"A": {"take": "T1", "start": 2,
                                                                                       "stop": 12}})
    assert st.stable == {"A": [30, 31], "B": [27, 28]}
    assert st.reference["B"]["start"] == 1 and st.reference["A"]["start"] == 2
    assert st.pca_components == 8 and st.extra == {}
    cal = calibrate.Settings.for_project(proj, excluded={"A_centre": [5]}, stride=None)
    assert cal.excluded == {"A_left": [3], "A_centre": [5]} and cal.stride == 1  # None: no override
    assert calibrate.options_from(cal.to_dict()).dist_terms == 1  # a solver option passes through `extra`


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
    project.config.stages["calibration"] = {"workers": 1}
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
    p.config.stages["training"] = {"epochs": 1, "hidden": [8, 8], "window": 29, "pad": True, "batch_size": 16,
                                   "threads": 1, "seed": 0}
    p.config.stages["evaluation"] = {"split": "train", "samples": 2}   # the tiny test split has no speaker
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
        take = sorted(p.config.takes)[0]
        p.config.stages["tracking"] = {"takes": [take], "cameras": ["A_left"], "stop": 20}
        p.save_config()
        return p, ["track", str(p.root), "--json"], _stable, lambda r: _stable(r.to_json())
    if name == "reconstruct":
        p = _reconstruction_project(tmp_path / "recon")
        return p, ["reconstruct", str(p.root), "--json"], lambda j: j, lambda r: r.to_json()
    p = request.getfixturevalue("learning_project")
    for need in NAMES[NAMES.index("corpus"): NAMES.index(name)]:  # the stages before it, run once
        if STAGES[NAMES.index(need)].module.load(p) is None:
            from app.jobs.base import JobContext
            from app.jobs.stage import run_stage

            run_stage(need, JobContext(), p)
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


@pytest.mark.parametrize("name", NAMES)
def test_run_load_and_cli_agree(name, tmp_path, request, qtbot, capsys):
    pytest.importorskip("PySide6")
    from app.cli import main

    project, argv, from_cli, from_result = _case(name, tmp_path, request)
    mod = STAGES[NAMES.index(name)].module
    if name not in ("ingest", "evaluate", "report"):
        assert mod.load(project) is None or name in ("track",)  # not run yet (the demo was tracked once)
    res = _gui_run(qtbot, name, project)
    assert isinstance(res, mod.Result)
    loaded = mod.load(project)
    assert loaded is not None and _same(loaded.to_json(), res.to_json())  # load() reads back what run() gave
    capsys.readouterr()
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert _same(from_cli(out), from_result(res)), f"{name}: CLI and GUI results differ"
    if name in ("ingest", "calibrate", "track", "reconstruct", "corpus"):  # the CLI ran on the project too
        assert _same(mod.load(project).to_json(), out)


def test_a_subject_a_rerun_from_the_gui_keeps_subject_b(tmp_path, qtbot):
    """The Reconstruction panel's re-run overrides subject A's span; B's span and stable points still hold."""
    from app.jobs import reconstruct
    from capture.project import Project

    p = _reconstruction_project(tmp_path / "recon")
    p.config.stages["reconstruction"] = {"reference": {"B": {"take": "T1", "start": 1, "stop": 11}},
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
    assert Project.open(p.root).config.stages["reconstruction"]["stable"] == {"B": [27, 28, 29, 30, 39, 42]}
