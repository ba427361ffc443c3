"""The second round of data safety (issue 26): each numbered case of the issue, run as written on a copy of a
small project, gives one line (exit 1 or 2) or a correct result, and every other file's sha256 is unchanged.

The project is built once per module and copied per test (a copy is milliseconds). Item 17 (workers dying
with their parent) and `study build --repeats` are covered by their own issues' tests.
"""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest
import tomli_w
from conftest import make_small_project
from safety_fixture import cli_process, digests, error_lines, lock_holder, run_cli

from capture.project import Project
from capture.store import write_array


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The small project with one stored shard (A_left landmarks of T01), built once."""
    root = tmp_path_factory.mktemp("round2") / "P"
    project = make_small_project(root)
    with project.store.transaction() as f:
        write_array(f, "takes/T01/A_left/landmarks", np.full((90, 68, 2), 20.0, np.float32), units="px",
                    stage="tracking")
        write_array(f, "takes/T01/A_left/status", np.ones(90, np.uint8), units="code", stage="tracking")
        write_array(f, "takes/T01/A_left/point_source", np.ones((90, 68), np.uint8), units="code", stage="tracking")
    project.close()
    return root


@pytest.fixture
def P(base, tmp_path):  # noqa: N802 - the issue's name for the project
    """A private copy of the project (tests may break it)."""
    root = tmp_path / "P"
    shutil.copytree(base, root, symlinks=True)
    return root


def refused(argv: list[str], *watch: Path, said: str = "") -> str:
    """Run the CLI: exit 1 or 2, one line (containing `said`), no traceback, every watched file unchanged."""
    before = digests(*watch)
    rc, _, err = run_cli([str(a) for a in argv])
    lines = error_lines(err)
    assert rc in (1, 2), (rc, err)
    assert len(lines) == 1 and "Traceback" not in err and "internal error" not in err, err
    assert said in lines[0], (said, lines[0])
    assert digests(*watch) == before
    return lines[0]


def toml(root: Path) -> dict:
    return tomllib.loads((root / "project.toml").read_text())


def write_toml(root: Path, data: dict) -> None:
    with open(root / "project.toml", "wb") as fh:
        tomli_w.dump(data, fh)


def stage(root: Path, table: str, **values) -> None:
    """Set project.toml [stages.<table>] values."""
    data = toml(root)
    data.setdefault("stages", {}).setdefault(table, {}).update(values)
    write_toml(root, data)


# -- 1-5: the one output rule ------------------------------------------------------------------------------
def test_01_screenshot_never_replaces_a_project_file_or_an_existing_png(P, tmp_path):
    pytest.importorskip("PySide6")
    for name in ("project.toml", "store.h5", "media/T01/A.wav"):
        refused(["gui", P, "--screenshot", P / name], P, said="--screenshot")
    shot = tmp_path / "old.png"
    shot.write_bytes(b"an older picture")
    refused(["gui", P, "--screenshot", shot], P, tmp_path, said="already exists")
    before = digests(P)
    rc, _, err = run_cli(["gui", str(P), "--screenshot", str(shot), "--force"])
    assert rc == 0, err
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and digests(P) == before
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_02_corpus_export_never_overwrites_a_shard_or_the_media(P):
    for out in ("store/takes/T01/A_left.h5", "media/T01/A.wav", "journal/x.h5", "markup.toml"):
        refused(["corpus", "export", P, "--out", P / out, "--force"], P, said="the project manages it")


def test_03_a_stage_setting_naming_the_store_is_refused(P):
    stage(P, "corpus", out=str(P / "store.h5"))
    refused(["corpus", "export", P], P, said="[stages.corpus] out")


def test_04_an_existing_default_corpus_needs_force(P):
    (P / "exports" / "corpus.h5").write_bytes(b"an earlier corpus")
    refused(["corpus", "export", P, "--seed", "7"], P, said="--force")


def test_05_the_suffix_numpy_adds_is_checked_before_writing(tmp_path):
    shapes = tmp_path / "X.npz"
    np.savez(shapes, shapes=np.random.default_rng(0).normal(0, 30, (20, 68, 3)))
    refused(["pose-from-shapes", shapes, "--out", tmp_path / "X", "--force"], tmp_path, said="also an input")
    from capture.media import write_wav

    sr = 16000
    write_wav(tmp_path / "a.wav", 0.3 * np.sin(2 * np.pi * 220 * np.arange(sr) / sr), sr)
    (tmp_path / "f.npy").write_bytes(b"older features")
    refused(["features", tmp_path / "a.wav", "--out", tmp_path / "f"], tmp_path, said="already exists")
    rc, _, err = run_cli(["features", str(tmp_path / "a.wav"), "--out", str(tmp_path / "g")])
    assert rc == 0 and np.load(tmp_path / "g.npy").ndim == 2, err


# -- 6-7: new and migrate never delete data -------------------------------------------------------------------
def test_06_new_refuses_a_folder_holding_a_store(P):
    shutil.move(P / "project.toml", P.parent / "project.toml")
    refused(["new", P], P, said="holds a project's data")


def _claim_schema_1(root: Path) -> None:
    with h5py.File(root / "store.h5", "r+") as f:
        f.attrs["schema_version"] = 1


def test_07_a_read_only_command_never_migrates_and_migrate_never_drops_shards(P):
    _claim_schema_1(P)
    refused(["info", P], P, said="headpose migrate")
    refused(["export", "landmarks", P, "--take", "T01", "--camera", "A_left", "--out", P.parent / "l.npz"], P,
            said="headpose migrate")
    refused(["migrate", P], P, said="already holds 1 shard")


# -- 8-10: a journal that cannot lose an acknowledged edit -----------------------------------------------------
def _edit(project: Project, frame: int, value: float) -> int:
    return project.journal.append("set_points", take="T01", camera="A_left", frame=frame, points=[0],
                                  xy=[[value, value]], n_points=68, frames=90)


def _applied(root: Path, frame: int) -> float:
    p = Project.open(root)
    try:
        return float(p.store.array("takes/T01/A_left/landmarks")[frame, 0, 0])
    finally:
        p.close()


def test_08_two_writers_of_the_journal_never_share_a_sequence_number(P):
    gui, cli = Project.open(P), Project.open(P)
    seqs = [_edit(gui, 1, 11.0), _edit(cli, 2, 12.0), _edit(gui, 3, 13.0), _edit(cli, 4, 14.0)]
    assert seqs == [1, 2, 3, 4]
    gui.close()
    cli.close()
    assert [_applied(P, f) for f in (1, 2, 3, 4)] == [11.0, 12.0, 13.0, 14.0]


def test_09_a_torn_last_line_is_cut_before_the_next_edit(P, capsys):
    p = Project.open(P)
    _edit(p, 1, 11.0)
    with open(p.journal.path, "a") as fh:
        fh.write('{"seq":2,"time":1,"op":"set_po')  # a crash mid-write
    seq = _edit(p, 2, 12.0)
    assert seq == 2 and "torn" in capsys.readouterr().err
    p.close()
    assert _applied(P, 1) == 11.0 and _applied(P, 2) == 12.0


def test_10_a_deleted_journal_restarts_above_the_applied_sequence(P):
    p = Project.open(P)
    for f in range(1, 4):
        _edit(p, f, 10.0 + f)
    p.checkpoint()
    p.journal.path.unlink()
    assert _edit(p, 5, 15.0) == 4
    p.close()
    assert _applied(P, 5) == 15.0


# -- 11-12: no stale whole-file writes; demo honours the lock -----------------------------------------------------
def test_11_a_stale_session_adding_a_take_keeps_the_take_another_process_added(P):
    from capture.project import Take

    gui = Project.open(P)  # holds the config in memory, as the GUI does
    rc, _, err = run_cli(["import", str(P), "--take", "T02", "--camera", f"A_left={P}/media/T01/A_left.mkv"])
    assert rc == 0, err
    gui.add_take(Take(name="T03", cameras=dict(gui.config.takes["T01"].cameras), frames=90))
    gui.close()
    assert sorted(toml(P)["takes"]) == ["T01", "T02", "T03"]


def test_12_demo_never_replaces_a_folder_it_did_not_make_or_one_being_written(P, monkeypatch):
    refused(["demo", "--size", "tiny", "--out", P], P, said="not made by `headpose demo`")
    (P / ".headpose-demo").write_text("made by `headpose demo`\n")
    monkeypatch.setenv("HEADPOSE_LOCK_WAIT_S", "0.3")
    holder = lock_holder(P, 30)
    try:
        refused(["demo", "--size", "tiny", "--out", P], P, said="is being written by")
    finally:
        holder.kill()
        holder.wait()


# -- 13-15: paths that cannot escape -------------------------------------------------------------------------------
def test_13_a_crafted_commit_manifest_is_refused_and_never_acted_on(P, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "v2.txt").write_text("keep me")
    (outside / "victim.txt").write_text("keep me too")
    (P / "store" / "commit.json").write_text(json.dumps(
        {"replace": ["../../outside/v2.txt"], "remove": [str(outside / "victim.txt")]}))
    refused(["info", P], P, outside, said="unfinished commit")
    refused(["reconstruct", P], P, outside, said="not a file of this store")
    for bad in ("[1, 2]", '{"replace": 5}', "{not json"):
        (P / "store" / "commit.json").write_text(bad)
        refused(["reconstruct", P], P, outside, said="commit manifest")


def test_14_a_symlinked_lock_is_never_followed(P, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (P / ".lock").unlink()
    (P / ".lock").symlink_to(victim)
    refused(["import", P, "--take", "T02", "--camera", f"A_left={P}/media/T01/A_left.mkv"], P, tmp_path,
            said="symlink")
    assert victim.read_text() == "precious"


def test_15_exports_or_models_symlinked_outside_are_refused(P, tmp_path):
    for name in ("exports", "models"):
        elsewhere = tmp_path / f"elsewhere-{name}"
        elsewhere.mkdir()
        shutil.rmtree(P / name)
        (P / name).symlink_to(elsewhere)
    refused(["corpus", "export", P], P, tmp_path, said="outside the project")
    refused(["aam", "build", P, "--camera", "A_left"], P, tmp_path, said="outside the project")


def test_15_a_journal_or_store_symlinked_outside_is_never_written_through(P, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(P / "store", elsewhere / "store")
    (elsewhere / "journal").mkdir()
    shutil.rmtree(P / "journal")
    (P / "journal").symlink_to(elsewhere / "journal")
    p = Project.open(P)
    with pytest.raises(Exception, match="journal is a symlink"):
        _edit(p, 1, 5.0)
    p.close()
    (P / "journal").unlink()
    (P / "journal").mkdir()
    shutil.rmtree(P / "store")
    (P / "store").symlink_to(elsewhere / "store")
    refused(["reconstruct", P], P, elsewhere, said="symlink leading out")


def test_15_a_stages_entry_that_is_no_table_is_one_line(P):
    data = toml(P)
    data["stages"] = {"reconstruction": 5}
    write_toml(P, data)
    refused(["reconstruct", P], P, said="is not a table")


# -- 16: read-only means read-only ---------------------------------------------------------------------------------
def test_16_read_only_commands_write_nothing_and_still_show_pending_edits(P, tmp_path):
    p = Project.open(P)
    _edit(p, 7, 33.0)
    p.close()
    shutil.rmtree(P / "store" / "lock", ignore_errors=True)
    (P / "store" / "lock").unlink(missing_ok=True)
    before = digests(P)
    out = tmp_path / "l.npz"
    rc, _, err = run_cli(["export", "landmarks", str(P), "--take", "T01", "--camera", "A_left", "--out", str(out)])
    assert rc == 0, err
    with np.load(out) as z:
        assert z["landmarks_px"][7, 0, 0] == 33.0  # the pending edit is in the export
    for argv in (["utterances", "list", str(P)], ["info", str(P)], ["corpus", "info", str(out)]):
        run_cli(argv)
    assert digests(P) == before and not (P / "store" / "lock").exists()
    shutil.rmtree(P / "journal")
    rc, _, err = run_cli(["info", str(P)])
    assert rc == 0, err
    assert not (P / "journal").exists() and not (P / "store" / "lock").exists()


# -- 18-19: bounded work; a full disk leaves nothing behind ---------------------------------------------------------
def test_18_alignment_budget_and_silent_sync_reference(P, tmp_path):
    from capture.media import write_wav
    from capture.sync import check_audible

    sr = 16000
    write_wav(tmp_path / "two.wav", 0.3 * np.sin(2 * np.pi * 220 * np.arange(2 * sr) / sr), sr)
    (tmp_path / "long.lab").write_text(" ".join(["hello"] * 20000))
    refused(["align", tmp_path / "two.wav", tmp_path / "long.lab", "--out", tmp_path / "a.TextGrid"], tmp_path,
            said="20000 words for 2.0 s")
    write_wav(tmp_path / "silent.wav", np.zeros(3 * sr), sr)
    with pytest.raises(Exception, match="silent or constant"):
        check_audible(np.full(sr, 0.2), "constant.wav")
    if _has_scratch_audio(P):  # the lavalier is synchronised against the camera's own sound
        refused(["import", P, "--take", "T02", "--camera", f"A_left={P}/media/T01/A_left.mkv",
                 "--audio", f"A={tmp_path / 'silent.wav'}"], P, said="silent.wav is silent or constant")


def _has_scratch_audio(root: Path) -> bool:
    from capture.media import extract_audio
    from geometry.errors import InputError

    try:
        extract_audio(root / "media/T01/A_left.mkv")
        return True
    except InputError:
        return False


def test_18_sync_reads_a_bounded_head_of_a_long_recording(tmp_path):
    import soundfile as sf

    from capture.ingest import read_head

    sf.write(tmp_path / "long.wav", np.random.default_rng(0).normal(0, 0.1, 44100 * 30).astype(np.float32), 44100)
    head = read_head(tmp_path / "long.wav", 2.0)
    assert len(head) == 32000  # 2 s at 16 kHz, not the 30 s of the file


def test_18_sync_correlation_matches_the_hand_written_one():
    from scipy.signal import fftconvolve

    from capture.sync import _whiten, audio_offset

    rng = np.random.default_rng(1)
    x = rng.normal(size=8000)
    old = np.concatenate([[x[0] - x.mean()], (x - x.mean())[1:] - 0.97 * (x - x.mean())[:-1]])
    assert np.allclose(_whiten(x), old)
    ref, sig = rng.normal(size=4000), rng.normal(size=3000)
    sig[500:2500] += ref[1200:3200]
    new = audio_offset(ref, sig, 1000, max_lag_s=5)
    r, s = _whiten(ref), _whiten(sig)
    corr = fftconvolve(r, s[::-1], mode="full")
    lags = np.arange(corr.size) - (s.size - 1)
    assert round(new.lag_s * 1000) == lags[np.argmax(corr)] == 700


def test_19_a_full_disk_during_import_copy_leaves_nothing_and_the_retry_works(P, monkeypatch):
    import capture.ingest as ingest

    real = shutil.copy2
    calls = []

    def full_on_second(src, dst):
        calls.append(src)
        if len(calls) == 2:
            Path(dst).write_bytes(b"half")
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(ingest.shutil, "copy2", full_on_second)
    args = ["import", P, "--take", "T02", "--copy", "--camera", f"A_left={P}/media/T01/A_left.mkv",
            "--audio", f"A={P}/media/T01/A.wav"]
    refused(args, P, said="the disk is full")
    assert not (P / "media" / "T02").exists() or not any((P / "media" / "T02").iterdir())
    monkeypatch.setattr(ingest.shutil, "copy2", real)
    rc, _, err = run_cli([str(a) for a in args])
    assert rc == 0, err
    assert (P / "media/T02/A_left.mkv").stat().st_size == (P / "media/T01/A_left.mkv").stat().st_size


# -- 20: internal errors that are user errors -----------------------------------------------------------------------
@pytest.mark.parametrize(("table", "values", "argv", "said"), [
    ("reconstruction", {"pca_components": -3}, ["reconstruct"], "pca_components = -3"),
    ("reconstruction", {"pca_components": "eight"}, ["reconstruct"], "pca_components = 'eight'"),
    ("corpus", {"seed": "x"}, ["corpus", "export"], "seed = 'x'"),
    ("reconstruction", {"smoothing_hz": -5}, ["reconstruct"], "smoothing_hz = -5"),
    ("reconstruction", {"outlier_px": float("nan")}, ["reconstruct"], "outlier_px = nan"),
    ("tracking", {"workers": -2}, ["track"], "workers = -2"),
    ("corpus", {"test_fraction": 2.0}, ["corpus", "export"], "test_fraction = 2.0"),
], ids=["pca-negative", "pca-text", "seed-text", "smoothing-negative", "outlier-nan", "workers-negative",
        "test-fraction-2"])
def test_20_21_stage_settings_are_schema_checked(P, table, values, argv, said):
    stage(P, table, **values)
    line = refused([*argv, P], P, said=said)
    assert f"[stages.{table}]" in line


@pytest.mark.parametrize("value", ["nan", "inf", "1e308"])
def test_20_utterance_csv_times_must_be_finite(P, tmp_path, value):
    csv = tmp_path / "u.csv"
    csv.write_text(f"take,subject,start_s,end_s,transcript\nT01,A,0.1,{value},hello\n")
    refused(["utterances", "import", P, csv], P, said="not finite times")


def test_20_markup_point_names_must_be_a_list(tmp_path):
    from capture.markup_io import read_markup
    from geometry.errors import InputError

    (tmp_path / "markup.toml").write_text('name = "m"\nn_points = 5\npoint_names = 5\n')
    with pytest.raises(InputError, match="point_names = 5 is not a list"):
        read_markup(tmp_path / "markup.toml")


def test_20_evaluate_string_or_complex_rotation_and_corpus_info_of_a_store(P, tmp_path):
    truth = np.random.default_rng(0).normal(0, 3, (200, 3))
    np.savez(tmp_path / "t.npz", rotation=truth)
    np.savez(tmp_path / "s.npz", rotation=np.array([["a", "b", "c"]] * 200))
    np.savez(tmp_path / "c.npz", rotation=truth + 1j)
    for bad in ("s.npz", "c.npz"):
        refused(["evaluate", "--truth", tmp_path / "t.npz", "--pred", tmp_path / bad], tmp_path,
                said="not real numbers")
    refused(["corpus", "info", P / "store.h5"], P, said="not a corpus")


def test_20_overlapping_textgrid_and_dense_phones_are_one_line(P, tmp_path):
    from capture.textgrid import write_textgrid

    tg = tmp_path / "over.TextGrid"
    tg.write_text('File type = "ooTextFile"\nObject class = "TextGrid"\n\nxmin = 0\nxmax = 2\ntiers? <exists>\n'
                  'size = 1\nitem []:\n    item [1]:\n        class = "IntervalTier"\n        name = "A"\n'
                  '        xmin = 0\n        xmax = 2\n        intervals: size = 2\n'
                  '        intervals [1]:\n            xmin = 0\n            xmax = 1.5\n            text = "a"\n'
                  '        intervals [2]:\n            xmin = 1\n            xmax = 2\n            text = "b"\n')
    refused(["utterances", "import", P, tg, "--take", "T01"], P)
    dense = tmp_path / "dense.TextGrid"
    write_textgrid(dense, {"A": [(i * 2 / 15000, (i + 1) * 2 / 15000, "AA1") for i in range(15000)]}, 2.0)
    refused(["utterances", "import", P, dense, "--take", "T01"], P, said="15000 labelled intervals")


def test_20_a_full_disk_during_corpus_export_is_one_line_and_leaves_no_partial_file(P, monkeypatch):
    from capture.outputs import atomic_output, is_disk_full

    out = P.parent / "c.h5"
    with pytest.raises(Exception) as e, atomic_output(out) as tmp:
        tmp.write_bytes(b"x" * 1000)
        raise OSError(28, "No space left on device")
    assert "the disk is full writing c.h5" in str(e.value) and "1000 bytes" in str(e.value)
    assert not out.exists() and not [p for p in P.parent.iterdir() if ".tmp" in p.name]
    assert is_disk_full(RuntimeError("Can't write data (file write failed: errno = 28, 23120 requested)"))


# -- 21: silent acceptances -----------------------------------------------------------------------------------------
def test_21_a_subject_listing_a_missing_or_anothers_camera_is_refused(P):
    data = toml(P)
    data["rig"]["subjects"][0]["cameras"].append("Z_none")
    write_toml(P, data)
    refused(["info", P], P, said="'Z_none', which is not in the rig")
    data["rig"]["subjects"][0]["cameras"][-1] = "B_left"
    write_toml(P, data)
    refused(["info", P], P, said="belongs to B")


def test_21_a_journal_record_with_a_negative_frame_is_refused(P):
    p = Project.open(P)
    with pytest.raises(Exception, match="frame = -1"):
        _edit(p, -1, 5.0)
    p.close()
    line = json.dumps({"seq": 1, "time": 0, "op": "set_points",
                       "args": {"take": "T01", "camera": "A_left", "frame": -1, "points": [0], "xy": [[5, 5]],
                                "n_points": 68, "frames": 90}})
    from capture.journal import _crc

    rec = json.loads(line)
    rec["crc"] = _crc(rec["op"], rec["args"])
    (P / "journal" / "edits.jsonl").write_text(json.dumps(rec) + "\n")
    refused(["reconstruct", P], P, said="frame = -1")


def test_21_far_landmarks_relink_to_1hz_and_refused_train(P, tmp_path):
    from capture.media import write_wav
    from tracking.markup import write_pts

    pts = np.full((68, 2), 20.0)
    pts[3] = 1e31
    write_pts(tmp_path / "f0005.pts", pts)
    refused(["annotate", "import", P, "--take", "T01", "--camera", "A_left", "--landmarks", tmp_path / "f0005.pts"],
            P, said="beyond")
    write_wav(tmp_path / "slow.wav", np.sin(np.arange(10.0)), 1)
    refused(["relink", P, tmp_path / "slow.wav", "--take", "T01", "--stream", "A", "--force"], P, said="1 Hz")
    (tmp_path / "text.h5").write_text("not a corpus")
    refused(["train", tmp_path / "text.h5", "--model", "blstm", "--out", tmp_path / "run"], P)
    assert not (tmp_path / "run").exists()


# -- acceptance: a GUI session making 200 edits while the CLI imports takes and annotations ------------------------
def test_gui_session_200_edits_while_cli_imports_takes_and_annotations(P, tmp_path):
    from app.jobs.tracking_session import TrackingSession
    from capture.project import Take
    from capture.store import STATUS
    from tracking.markup import write_pts

    for fr in (40, 41, 42):
        write_pts(tmp_path / f"frame_{fr:04d}.pts", np.full((68, 2), 10.0 + fr % 20))
    gui = Project.open(P)
    session = TrackingSession(gui, "T01", "A")  # the Tracking panel's API: journal first, then memory
    video, wav = P / "media/T01/A_left.mkv", P / "media/T01/A.wav"
    procs = [cli_process("import", str(P), "--take", t, "--camera", f"A_left={video}", "--audio", f"A={wav}",
                         "--json") for t in ("T02", "T03", "T04")]
    procs.append(cli_process("annotate", "import", str(P), "--take", "T01", "--camera", "A_centre",
                             "--landmarks", str(tmp_path / "frame_*.pts"), "--json"))
    acked: dict[tuple[str, int], tuple[int, float]] = {}
    seqs = []
    for i in range(200):
        cam, frame = ("A_left", "A_centre")[i % 2], i % 30
        value = 1.0 + i
        seqs.append(session.move_points(cam, frame, [5], np.array([[value, value]])))
        acked[(cam, frame)] = (seqs[-1], value)
        if i == 100:  # the GUI writes project.toml too, from its config loaded before the imports
            gui.add_take(Take(name="T05", cameras=dict(gui.config.takes["T01"].cameras), frames=90))
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, [r[1] for r in results]
    gui.close()
    assert len(set(seqs)) == 200
    again = Project.open(P)
    for (cam, frame), (_, value) in acked.items():
        lm = again.store.array(f"takes/T01/{cam}/landmarks")
        assert lm[frame, 5, 0] == value, (cam, frame)
        assert again.store.array(f"takes/T01/{cam}/status")[frame] == STATUS["corrected"]
    keys = [k.decode() if isinstance(k, bytes) else k for k in again.store.array("annotations/A_centre/keys")]
    assert {"T01:40", "T01:41", "T01:42"} <= set(keys)
    assert sorted(again.config.takes) == ["T01", "T02", "T03", "T04", "T05"]
    again.close()
