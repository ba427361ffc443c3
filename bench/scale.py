"""Benchmark: how the sharded store and the stages scale with the size of the shoot (no video needed).

Builds synthetic projects of a given length (project.toml + store; media files absent, so `info` and the
GUI report them missing): the dyadic rig's cameras from the demo rig's camera model, a face-like 68-point
head nodding in front of them, projected into every camera as tracked landmarks (f32 frames x 68 x 2,
status, fit error, point source: what tracking writes), 16 kHz noise audio per subject, speaker utterances
of 3 s every 4 s, a calibration, and each subject's true pose (as reconstruction would write it, so the
corpus export runs without the reconstruction). Takes are 6 minutes long, so a project grows by takes.

Then, for each size, each operation in a fresh subprocess (time of the operation itself; peak RSS of the
process: VmHWM, see peak_rss_mb): project open with a pending 100-record journal, one edit flush, one
stream's re-track write, reconstruction of one take and of the whole corpus (app.jobs.reconstruct.run),
corpus export (app.jobs.corpus.run; no TextGrids, so phones are empty), `headpose info`, the GUI
main window opening the project offscreen (panels other than the Pipeline page load when first shown), and
the Corpus panel's corpus loading alone; plus the disk used. The built project carries the stage records
(and their summaries) that calibrate, track and reconstruct save, written by app.jobs.stage.save_record.
Results are merged into OUT/results.json (--interleave), so operations can be measured in separate runs and
the table printed from all of them. Prints a table and each operation's growth exponent (log-log slope
against hours).

--cluster: real tracking, the kernel `track` runs (app.jobs.track.track_stream_task: decode the H.264 stream,
AAM fits, quality and re-detection; the submitter writes each stream to the store) on the streams of a tiny
demo project (generated once at OUT/demo-tiny with an AAM per camera, or --project), through
tracking.executor's Dask executor on a LocalCluster of each --workers size (or a running --scheduler):
frames/s, efficiency per worker, where the time goes (decode, fit, quality/detection, the submitter's write,
scheduling), and a projection to 16 and 64 cores from those parts naming what stops linear scaling.

Usage: .venv/bin/python bench/scale.py --hours 0.1 0.5 1.5 6 --cameras 6 --out DIR [--json]
       .venv/bin/python bench/scale.py --cluster --workers 1 2 [--scheduler tcp://HOST:8786] [--json]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from capture.calibration_store import save_cameras  # noqa: E402
from capture.project import MediaRef, Project, Take  # noqa: E402
from capture.rig import Rig, dyadic_rig  # noqa: E402
from capture.store import STATUS  # noqa: E402
from capture.utterances import write_table  # noqa: E402
from geometry.camera import Camera  # noqa: E402
from geometry.rotations import euler_to_matrix  # noqa: E402

TAKE_MIN = 6.0
AUDIO_HZ = 16000
UTT_S, UTT_EVERY_S = 3.0, 4.0
THESIS_STREAM_FRAMES = 7.8e6
OPS = ("open_journal", "edit_flush", "retrack", "info", "reconstruct_take", "reconstruct_all", "export", "gui",
       "corpus_view")
SMALL_OPS = ("open_journal", "edit_flush", "retrack")  # repeated: median of three fresh processes


# -- building a synthetic project -----------------------------------------------------------------------
def scale_rig(n_cameras: int) -> Rig:
    """The dyadic rig with n_cameras (4 or 6: two or three per subject; pairs kept where both remain)."""
    if n_cameras not in (4, 6):
        raise SystemExit("--cameras must be 4 or 6 (two or three per subject, reconstruction needs two)")
    rig = dyadic_rig()
    keep = {c.name for c in rig.cameras if n_cameras == 6 or c.position != "right"}
    rig.cameras = [c for c in rig.cameras if c.name in keep]
    for s in rig.subjects:
        s.cameras = [c for c in s.cameras if c in keep]
    rig.pairs = [p for p in rig.pairs if set(p) <= keep]
    return rig


def face_mm() -> np.ndarray:
    """68 face-like points (head frame, mm): the tracking tests' shape."""
    sys.path.insert(0, str(REPO / "tests"))
    from tracking_fixture import face_points_mm

    return face_points_mm()


def take_motion(frames: int, rng: np.random.Generator, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Smooth head motion: angles (frames, 3) deg and translations (frames, 3) mm."""
    t = np.arange(frames) / fps
    ph = rng.uniform(0, 2 * np.pi, 6)
    ang = np.stack([8 * np.sin(2 * np.pi * 0.31 * t + ph[0]), 12 * np.sin(2 * np.pi * 0.13 * t + ph[1]),
                    4 * np.sin(2 * np.pi * 0.21 * t + ph[2])], 1)
    trans = np.stack([6 * np.sin(2 * np.pi * 0.05 * t + ph[3]), 4 * np.sin(2 * np.pi * 0.07 * t + ph[4]),
                      10 * np.sin(2 * np.pi * 0.03 * t + ph[5])], 1)
    return ang, trans


def stream_result(lm: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Arrays shaped like one tracked stream (what app.jobs.track.write_stream writes)."""
    n = len(lm)
    return {"landmarks": lm.astype(np.float32), "fit_error": rng.uniform(0.02, 0.2, n).astype(np.float32),
            "status": np.full(n, STATUS["tracked"], np.uint8), "iterations": np.full(n, 12, np.uint16),
            "point_source": np.full(lm.shape[:2], STATUS["tracked"], np.uint8),
            "badness": rng.uniform(0, 0.5, n).astype(np.float32)}


def write_pose(f: Any, take: str, subject: str, ang: np.ndarray, trans: np.ndarray,
               rng: np.random.Generator) -> None:
    """Reconstruction-shaped pose (the true motion) and 8 PCA coefficients, so corpus export can run on a
    project whose reconstruction was not run (at 6 h it does not fit this machine's memory)."""
    from capture.store import write_array

    write_array(f, f"takes/{take}/{subject}/pose", np.hstack([ang, trans]).astype(np.float32),
                units="nod, yaw, roll deg; tx, ty, tz mm", stage="bench/scale.py")
    write_array(f, f"takes/{take}/{subject}/pca", rng.normal(0, 1, (len(ang), 8)).astype(np.float32),
                units="whitened", stage="bench/scale.py")


def utterance_rows(take: str, frames: int, subjects: list[str], fps: float) -> list[dict[str, Any]]:
    """Speaker rows of UTT_S seconds every UTT_EVERY_S, subjects alternating."""
    rows = []
    for k, start_s in enumerate(np.arange(0.5, frames / fps - UTT_S, UTT_EVERY_S)):
        a, b = int(round(start_s * fps)), int(round((start_s + UTT_S) * fps))
        s = subjects[k % len(subjects)]
        rows.append({"id": f"{take}-u{k + 1:03d}", "take": take, "subject": s, "role": "speaker", "voice": s,
                     "start_frame": a, "end_frame": b, "start_s": a / fps, "end_s": b / fps,
                     "transcript": "synthetic", "scene": "", "excluded": False, "excluded_spans": [],
                     "neutral": False})
    return rows


def build(out: Path, hours: float, n_cameras: int, seed: int = 0) -> dict[str, Any]:
    """Write a synthetic project of `hours` of footage at `out` (replacing one there); returns its size."""
    from app.jobs.track import write_stream
    from capture.synthetic.rig import make_cameras, seats, size_spec

    if out.exists():
        shutil.rmtree(out)
    rig = scale_rig(n_cameras)
    project = Project.create(out, rig, name=f"scale-{hours}h")
    rng = np.random.default_rng(seed)
    cams: dict[str, Camera] = make_cameras(rig, size_spec("full"), rng)
    seat = seats(rig)
    with project.store.transaction() as f:
        save_cameras(f, cams)
    fps = float(rig.frame_rate)
    take_frames = int(round(TAKE_MIN * 60 * fps))
    total = int(round(hours * 3600 * fps))
    head = face_mm()
    rows: list[dict[str, Any]] = []
    subjects = [s.name for s in rig.subjects]
    k = 0
    while k * take_frames < total:
        name = f"S{k + 1:03d}"
        frames = min(take_frames, total - k * take_frames)
        take = Take(name, frames=frames,
                    cameras={c.name: MediaRef(f"media/{name}/{c.name}.mkv", info={"frames": frames})
                             for c in rig.cameras},
                    audio={s: MediaRef(f"media/{name}/{s}.wav") for s in subjects})
        project.config.takes[name] = take
        motions = {}
        for s in rig.subjects:
            ang, trans = take_motion(frames, rng, fps)
            motions[s.name] = (ang, trans)
            R_s, t_s = seat[s.name]
            shapes = np.einsum("fij,mj->fmi", euler_to_matrix(ang), head) + trans[:, None, :]
            world = shapes @ R_s.T + t_s
            for c in s.cameras:
                lm = cams[c].project(world) + rng.normal(0, 0.3, world.shape[:2] + (2,))
                with project.store.transaction() as f:
                    write_stream(f, name, c, stream_result(lm, rng), parameters={"executor": "bench/scale.py"})
        with project.store.transaction() as f:
            for s in subjects:
                audio = (rng.standard_normal(int(frames / fps * AUDIO_HZ), np.float32) * 0.05)
                f.create_dataset(f"takes/{name}/audio/{s}", data=audio)
                write_pose(f, name, s, *motions[s], rng)
        rows += utterance_rows(name, frames, subjects, fps)
        k += 1
    with project.store.transaction() as f:
        write_table(f, rows)
    project.save_config()
    write_records(project, cams)
    project.close()
    return {"takes": k, "stream_frames": total * len(rig.cameras), "utterances": len(rows)}


def write_records(project: Project, cams: dict[str, Camera]) -> None:
    """The stage records (with their summaries) that calibrate, track and reconstruct would have saved for
    what build wrote, through the function those stages end with (app.jobs.stage.save_record), so `info` and
    the GUI read the summaries as on a project the pipeline ran on, not the scan of an older project."""
    from app.jobs import calibrate, reconstruct, track
    from app.jobs.stage import save_record

    save_record(project, "calibrate", calibrate.Result(
        cameras={c: {"fx": float(cam.K[0, 0]), "fy": float(cam.K[1, 1]), "cx": float(cam.K[0, 2]),
                     "cy": float(cam.K[1, 2])} for c, cam in cams.items()}))
    streams = []
    for take in project.config.takes:
        for cam in project.config.rig.camera_names():
            frames = int(project.config.takes[take].frames)
            streams.append({"take": take, "camera": cam, "frames": frames, "tracked": frames, "uncertain": 0,
                            "failed": 0, "no_face": 0, "annotated": 0, "corrected": 0})
    save_record(project, "track", track.Result(streams=streams, executor="bench/scale.py"))
    subjects = [s.name for s in project.config.rig.subjects]
    save_record(project, "reconstruct", reconstruct.Result(takes={t: {s: {} for s in subjects}
                                                                  for t in project.config.takes}))


def disk_bytes(root: Path) -> int:
    """Bytes of every file under root."""
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def sizes_gb(root: Path) -> dict[str, float]:
    """GB on disk: the project without its exports (store, project.toml, journal) and the exported corpus."""
    corpus = root / "exports" / "corpus.h5"
    corpus_b = corpus.stat().st_size if corpus.exists() else 0
    return {"disk_gb": (disk_bytes(root) - disk_bytes(root / "exports")) / 1e9, "corpus_gb": corpus_b / 1e9}


# -- operations, each run in a fresh process (`--op NAME --project DIR`) --------------------------------
def _journal_edits(project: Project, n: int, take: str | None = None) -> None:
    """Append n set_points edits spread over the cameras of one take (as a session in the GUI makes them)."""
    take = take or sorted(project.config.takes)[len(project.config.takes) // 2]
    cams = project.config.rig.camera_names()
    rng = np.random.default_rng(n)
    for i in range(n):
        project.journal.append("set_points", take=take, camera=cams[i % len(cams)], frame=int(rng.integers(0, 1000)),
                               points=[int(i % 68)], xy=[[100.0 + i, 200.0]], n_points=68, source="corrected")


def op_open_journal(root: Path) -> float:
    """Project.open with 100 pending journal records (appended by the parent before this process)."""
    t0 = time.perf_counter()
    Project.open(root).close()
    return time.perf_counter() - t0


def op_edit_flush(root: Path) -> float:
    """One journalled edit, applied to the store (append + checkpoint)."""
    p = Project.open(root)
    t0 = time.perf_counter()
    _journal_edits(p, 1)
    p.checkpoint()
    return time.perf_counter() - t0


def op_retrack(root: Path) -> float:
    """One stream's re-track result written to the store (app.jobs.track.write_stream in a transaction)."""
    from app.jobs.track import write_stream

    p = Project.open(root)
    take = sorted(p.config.takes)[-1]
    cam = p.config.rig.camera_names()[0]
    lm = p.store.array(f"takes/{take}/{cam}/landmarks")
    result = stream_result(lm + 0.1, np.random.default_rng(1))
    t0 = time.perf_counter()
    with p.store.transaction() as f:
        write_stream(f, take, cam, result, overwrite_edits=True)
    return time.perf_counter() - t0


def _reconstruct(root: Path, takes: list[str] | None) -> float:
    """app.jobs.reconstruct.run over `takes` (None: all)."""
    from app.jobs import reconstruct
    from app.jobs.base import JobContext

    p = Project.open(root)
    t0 = time.perf_counter()
    reconstruct.run(JobContext(), p, reconstruct.Settings.for_project(p, takes=takes))
    return time.perf_counter() - t0


def op_reconstruct_take(root: Path) -> float:
    """Reconstruction of the first take."""
    return _reconstruct(root, [sorted(Project.open(root, replay=False).config.takes)[0]])


def op_reconstruct_all(root: Path) -> float:
    """Reconstruction of every take."""
    return _reconstruct(root, None)


def op_export(root: Path) -> float:
    """Corpus export (pose from the reconstruction) to exports/corpus.h5."""
    from app.jobs import corpus
    from app.jobs.base import JobContext

    p = Project.open(root)
    t0 = time.perf_counter()
    corpus.run(JobContext(), p, corpus.Settings.for_project(p, pose_source="store"))
    return time.perf_counter() - t0


def op_info(root: Path) -> float:
    """`headpose info PROJECT --json`, in this process."""
    import contextlib
    import io

    from app.cli import main

    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()) as buf:
        rc = main(["info", str(root), "--json"])
    if rc != 0 or "missing" not in buf.getvalue():
        raise SystemExit(f"info failed (rc {rc}) or did not report the missing media")
    return time.perf_counter() - t0


def op_gui(root: Path) -> float:
    """The GUI's main window opening the project offscreen (events processed once): the Pipeline page and the
    project browser; the other panels load the project when first shown (lazily), so the Corpus panel's
    loading of exports/corpus.h5 is checked after the timing (corpus_view times it)."""
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    from PySide6.QtWidgets import QApplication

    from app.gui.main_window import MainWindow

    app = QApplication.instance() or QApplication([])
    win = MainWindow()
    t0 = time.perf_counter()
    ok = win.open_project(root)
    app.processEvents()
    dt = time.perf_counter() - t0
    if not ok:
        raise SystemExit(f"GUI did not open the project: {win.last_error}")
    if (root / "exports" / "corpus.h5").exists() and win.panels["Corpus"].corpus is None:
        raise SystemExit("the Corpus panel did not load exports/corpus.h5")
    return dt


def op_corpus_view(root: Path) -> float:
    """The Corpus panel's data loading alone: the utterance index at open (load_corpus_view) and the pose
    statistics and plot sample its Distribution tab streams when shown (corpus_distribution)."""
    from app.jobs.corpus import corpus_distribution, load_corpus_view

    path = root / "exports" / "corpus.h5"
    if not path.exists():
        raise SystemExit(f"no corpus at {path}: run the export op first")
    t0 = time.perf_counter()
    view = load_corpus_view(path)
    view.update(corpus_distribution(path, view["utterances"]))  # as when the Distribution tab is shown
    dt = time.perf_counter() - t0
    if not view["utterances"] or not view["pose_stats"]:
        raise SystemExit("the corpus view is empty")
    return dt


def run_op(op: str, root: Path) -> dict[str, float]:
    """Run one operation in a fresh interpreter; its seconds and peak RSS (MB)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--op", op, "--project", str(root)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, "PYTHONPATH": str(REPO), "QT_QPA_PLATFORM": "offscreen"})
    if r.returncode != 0:
        raise SystemExit(f"{op} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def child(op: str, root: Path) -> None:
    """Entry point of the per-operation process: prints {seconds, peak_rss_mb}."""
    seconds = globals()[f"op_{op}"](root)
    print(json.dumps({"seconds": seconds, "peak_rss_mb": peak_rss_mb()}))


def peak_rss_mb() -> float:
    """This process's peak resident set (MB): VmHWM, which starts afresh at exec (ru_maxrss of an exec'd
    child also counts the forking parent's pages), else ru_maxrss."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(root: Path, ops: list[str]) -> dict[str, dict[str, float]]:
    """Every requested operation on one project (small ones: median of three fresh processes)."""
    out: dict[str, dict[str, float]] = {}
    for op in ops:
        runs = []
        for _ in range(3 if op in SMALL_OPS else 1):
            if op == "open_journal":
                p = Project.open(root)
                _journal_edits(p, 100)
                p.close()
            runs.append(run_op(op, root))
        mid = sorted(runs, key=lambda r: r["seconds"])[len(runs) // 2]
        out[op] = mid
        print(f"  {op:18s} {mid['seconds']:9.3f} s  {mid['peak_rss_mb']:8.1f} MB", flush=True)
    return out


def measure_interleaved(roots: dict[float, Path], ops: list[str], rounds: int) -> dict[float, dict[str, Any]]:
    """Every operation on every size, sizes alternating within each round (a shared machine's load hits them
    alike); the best round of each is kept."""
    best: dict[float, dict[str, dict[str, float]]] = {h: {} for h in roots}
    for _ in range(rounds):
        for op in ops:
            for h, root in roots.items():
                if op == "open_journal":
                    p = Project.open(root)
                    _journal_edits(p, 100)
                    p.close()
                r = run_op(op, root)
                if op not in best[h] or r["seconds"] < best[h][op]["seconds"]:
                    best[h][op] = r
                print(f"  {h:g} h {op:18s} {r['seconds']:9.3f} s  {r['peak_rss_mb']:8.1f} MB", flush=True)
    return {h: {"ops": best[h]} for h in roots}


def merge_saved(path: Path, results: dict[float, dict[str, Any]]) -> dict[float, dict[str, Any]]:
    """Fold earlier runs' results saved at `path` (JSON) under this run's, save the union, return it: the
    table's operations can then be measured in separate runs (a long one in the background)."""
    saved: dict[float, dict[str, Any]] = {}
    if path.exists():
        saved = {float(h): r for h, r in json.loads(path.read_text()).items()}
    for h, r in results.items():
        old = saved.setdefault(h, {"ops": {}})
        old["ops"] = {**old.get("ops", {}), **r.get("ops", {})}
        old.update({k: v for k, v in r.items() if k != "ops" and v == v})  # NaN (not measured) keeps the old
    path.write_text(json.dumps({str(h): r for h, r in sorted(saved.items())}, indent=1))
    return saved


def slope(xs: list[float], ys: list[float]) -> float:
    """Growth exponent: least-squares slope of log y against log x."""
    ok = [(x, y) for x, y in zip(xs, ys) if x > 0 and y > 0]
    if len(ok) < 2:
        return float("nan")
    lx, ly = np.log([x for x, _ in ok]), np.log([y for _, y in ok])
    return float(np.polyfit(lx, ly, 1)[0])


def table(results: dict[float, dict[str, Any]], ops: list[str]) -> str:
    """Seconds and peak MB per operation and size, and the growth exponents."""
    hours = sorted(results)
    head = f"{'operation':18s}" + "".join(f"{h:>8g} h s / MB   " for h in hours) + "  exp(s)  exp(MB)"
    lines = [head, "-" * len(head)]
    for op in ops:
        cells = []
        for h in hours:
            r = results[h]["ops"].get(op)
            cells.append(f"{r['seconds']:9.3f} / {r['peak_rss_mb']:6.0f}   " if r else f"{'-':>17s}   ")
        secs = [results[h]["ops"][op]["seconds"] for h in hours if op in results[h]["ops"]]
        mbs = [results[h]["ops"][op]["peak_rss_mb"] for h in hours if op in results[h]["ops"]]
        hs = [h for h in hours if op in results[h]["ops"]]
        lines.append(f"{op:18s}" + "".join(cells) + f"  {slope(hs, secs):6.2f}  {slope(hs, mbs):6.2f}")
    for key, label in (("disk_gb", "project (GB)"), ("corpus_gb", "corpus.h5 (GB)")):
        gb = [float(results[h].get(key, float("nan"))) for h in hours]
        lines.append(f"{label:18s}" + "".join(f"{d:17.2f}   " for d in gb) + f"  {slope(hours, gb):6.2f}")
    lines.append(f"{'build (s)':18s}" + "".join(f"{results[h].get('build_s', float('nan')):17.1f}   " for h in hours))
    return "\n".join(lines)


# -- cluster ------------------------------------------------------------------------------------------
def demo_project(root: Path):
    """A tiny demo project with an AAM per camera of subject A (annotated from its ground truth), generated
    once at `root` (the real footage stand-in: rendered H.264 frames, as `headpose demo` makes them)."""
    from app.demo.annotation import choose_training_frames
    from app.demo.scoring.tracking import demo_annotation
    from capture import groundtruth
    from capture.synthetic import generate
    from tracking.annotations import annotate, build_camera_model

    if (root / "models" / "aam").is_dir():
        return Project.open(root)
    print(f"generating a tiny demo project at {root} ...", file=sys.stderr, flush=True)
    project = generate(root, size="tiny", seed=0)
    gt = groundtruth.load(project.root)
    take = sorted(project.config.takes)[0]
    cams = ["A_left", "A_centre", "A_right"]
    for cam in cams:
        labels, usable = demo_annotation(gt, take, cam, "A")
        for fr in choose_training_frames(gt.pose[take]["A"], usable, 6, labels, 3):
            annotate(project, take, cam, fr, labels[fr], len(labels))
    project.checkpoint()
    for cam in cams:
        build_camera_model(project, cam)
    return project


def cluster_bench(project_root: Path, workers_list: list[int], repeats: int,
                  scheduler: str | None = None, rounds: int = 1) -> dict[str, Any]:
    """Real tracking through dask.distributed: app.jobs.track's own kernel (decode, AAM fits, quality, the
    submitter's store write) on a LocalCluster of each size in `workers_list` (or at `scheduler`); with
    `rounds` > 1 the sizes run interleaved that many times and each keeps its fastest run (a shared machine's
    noise only ever slows a run down)."""
    from app.jobs.track import stream_tasks, stream_worker_init, track_stream_task, write_stream
    from tracking.executor import DaskExecutor, local_cluster

    project = demo_project(project_root)
    modelled = sorted(p.stem for p in (project_root / "models" / "aam").glob("*.h5"))
    base = stream_tasks(project, cameras=modelled)  # the cameras with an AAM (subject A's)
    rows = []
    for n in ([0] if scheduler else workers_list) * max(int(rounds), 1):
        tasks = [dict(t) for _ in range(max(repeats, 1)) for t in base]
        got: list[dict[str, float]] = []
        write_s = [0.0]

        def on_result(task, result, error, got=got, write_s=write_s):
            if error is not None:
                raise error
            got.append({k: float(result[k]) for k in ("seconds", "fit_seconds", "decode_seconds", "frames")})
            t = time.perf_counter()
            with project.store.transaction() as f:  # the submitter writes, as the tracking job does
                write_stream(f, task["take"], task["camera"], result, overwrite_edits=True)
            write_s[0] += time.perf_counter() - t

        if scheduler:
            address, cl = scheduler, None
        else:
            cl = local_cluster(n)
            address = cl.scheduler_address
        try:
            ex = DaskExecutor(address, initializer=stream_worker_init)
            if cl is None:
                from dask.distributed import Client

                with Client(address, timeout=20) as c:
                    n = len(c.scheduler_info()["workers"])
            t0 = time.perf_counter()
            ready = [t0]
            ex.run(track_stream_task, tasks, on_result, on_ready=lambda ready=ready: ready.__setitem__(
                0, time.perf_counter()))
            end = time.perf_counter()
            startup = ready[0] - t0  # connect and initialise the workers: paid once per run, not per frame
            wall = end - ready[0]
        finally:
            if cl is not None:
                cl.close()
        frames = sum(g["frames"] for g in got)
        busy = sum(g["seconds"] for g in got)
        fit = sum(g["fit_seconds"] for g in got)
        decode = sum(g["decode_seconds"] for g in got)
        parts = {"decode_s": decode, "fit_s": fit, "quality_detect_s": busy - fit - decode, "write_s": write_s[0],
                 "scheduling_s": max(wall * n - busy - write_s[0], 0.0)}
        rows.append({"workers": n, "frames": int(frames), "tasks": len(tasks), "wall_s": wall, "startup_s": startup,
                     "frames_per_s": frames / wall, "worker_s_per_frame": busy / frames,
                     "write_s_per_frame": write_s[0] / frames,
                     "scheduling_s_per_task": parts["scheduling_s"] / len(tasks),
                     "time_s": parts})
        print(f"  {n} workers: {frames / wall:8.1f} frames/s ({int(frames)} frames, {len(tasks)} streams, "
              f"{wall:.1f} s after {startup:.1f} s of start-up);"
              f" per frame {busy / frames * 1e3:.2f} ms in a worker (decode {decode / frames * 1e3:.2f}, fit "
              f"{fit / frames * 1e3:.2f}), write {write_s[0] / frames * 1e3:.3f} ms; scheduling "
              f"{parts['scheduling_s']:.1f} worker-s", flush=True)
    best: dict[int, dict[str, Any]] = {}
    for r in rows:
        if r["workers"] not in best or r["frames_per_s"] > best[r["workers"]]["frames_per_s"]:
            best[r["workers"]] = {**r, "runs_frames_per_s": [x["frames_per_s"] for x in rows
                                                             if x["workers"] == r["workers"]]}
    rows = list(best.values())
    one = rows[0]
    for r in rows:
        r["efficiency_per_worker"] = r["frames_per_s"] / r["workers"] / (one["frames_per_s"] / one["workers"])
        r["speedup_vs_first"] = r["frames_per_s"] / one["frames_per_s"]
    proj = projection(rows[-1])
    load = os.getloadavg()
    print(f"  load average {load[0]:.1f}; " + "; ".join(
        f"{c} cores: {p['frames_per_s']:.0f} frames/s, 6 h shoot {p['hours_for_thesis_corpus']:.2f} h "
        f"(limit: {p['limit']})" for c, p in proj.items()), flush=True)
    return {"kernel": "aam", "rows": rows, "projection": proj, "load_average": load[0],
            "cpu_count": os.cpu_count()}


def projection(row: dict[str, Any], cores=(16, 64)) -> dict[int, dict[str, Any]]:
    """Frames/s on more cores from the measured parts: workers scale linearly until the one submitter's store
    writes (serial) or the scheduler's per-task cost saturate, whichever comes first."""
    frames_per_task = row["frames"] / row["tasks"]
    out = {}
    for c in cores:
        workers = c / row["worker_s_per_frame"]
        writer = 1.0 / max(row["write_s_per_frame"], 1e-12)
        sched = frames_per_task / max(row["scheduling_s_per_task"], 1e-6) * c  # overhead paid per worker
        fps = min(workers, writer)
        limit = "workers (CPU)" if workers <= writer else "the submitter's store writer"
        fps = 1.0 / (1.0 / fps + 1.0 / sched)
        out[c] = {"frames_per_s": fps, "hours_for_thesis_corpus": THESIS_STREAM_FRAMES / fps / 3600,
                  "limit": limit, "writer_frames_per_s": writer}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, nargs="+", default=[0.1, 0.5, 1.5, 6.0])
    ap.add_argument("--cameras", type=int, default=6)
    ap.add_argument("--out", type=Path, default=Path("/tmp/headpose-scale"))
    ap.add_argument("--ops", nargs="+", default=list(OPS), choices=OPS)
    ap.add_argument("--build-only", action="store_true", help="build the projects, measure nothing")
    ap.add_argument("--keep-all", action="store_true", help="keep every size's project (default: the largest)")
    ap.add_argument("--cluster", action="store_true", help="real AAM tracking through Dask instead of the store run")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--scheduler", help="--cluster: a running dask scheduler (tcp://host:8786), not LocalClusters")
    ap.add_argument("--rounds", type=int, default=3,
                    help="--cluster: run the worker counts interleaved this many times, keep each one's fastest")
    ap.add_argument("--repeats", type=int, default=8,
                    help="--cluster: each demo stream tracked this many times (8: 24 streams, ~8000 frames, so the "
                         "tail of the last stream and the per-stream set-up weigh as little as in a real shoot)")
    ap.add_argument("--interleave", type=int, metavar="ROUNDS",
                    help="build (or --reuse) every size first, then measure sizes alternately, best of ROUNDS")
    ap.add_argument("--reuse", action="store_true", help="measure projects already built at OUT/<hours>h")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--op", help=argparse.SUPPRESS)
    ap.add_argument("--project", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.op:
        child(args.op, args.project)
        return
    if args.cluster:
        res = cluster_bench(args.project or args.out / "demo-tiny", args.workers, args.repeats, args.scheduler,
                            args.rounds)
        if args.json:
            print(json.dumps(res, indent=1))
        return
    results: dict[float, dict[str, Any]] = {}
    hours = sorted(args.hours)
    if args.interleave:
        roots = {h: args.out / f"{h:g}h" for h in hours}
        built_s: dict[float, float] = {}
        for h, root in roots.items():
            if not (args.reuse and (root / "project.toml").exists()):
                t0 = time.perf_counter()
                build(root, h, args.cameras)
                built_s[h] = time.perf_counter() - t0
        results = measure_interleaved(roots, args.ops, args.interleave)
        for h, root in roots.items():
            results[h].update(build_s=built_s.get(h, float("nan")), **sizes_gb(root))
        merged = merge_saved(args.out / "results.json", results)
        print(table({h: merged[h] for h in hours}, [op for op in OPS if any(op in merged[h]["ops"] for h in hours)]))
        if args.json:
            print(json.dumps({str(h): r for h, r in results.items()}, indent=1))
        return
    for h in hours:
        root = args.out / f"{h:g}h"
        t0 = time.perf_counter()
        size = build(root, h, args.cameras)
        results[h] = {**size, "build_s": time.perf_counter() - t0, **sizes_gb(root)}
        print(f"{h:g} h: {size['takes']} takes, {size['stream_frames']} stream-frames, "
              f"{results[h]['disk_gb']:.2f} GB, built in {results[h]['build_s']:.1f} s", flush=True)
        if not args.build_only:
            results[h]["ops"] = measure(root, args.ops)
        if h != hours[-1] and not args.keep_all:
            shutil.rmtree(root)
    if not args.build_only:
        print(table(results, args.ops))
    if args.json:
        print(json.dumps({str(h): r for h, r in results.items()}, indent=1))


if __name__ == "__main__":
    main()
