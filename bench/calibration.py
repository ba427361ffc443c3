"""Benchmark: calibration detection frames/s and solve time on the demo footage, against a plain
single-threaded OpenCV loop (findChessboardCorners + cornerSubPix, calibrateCamera, stereoCalibrate) run
on the same frames in the same process.

    .venv/bin/python bench/calibration.py [PROJECT] [--size tiny|demo] [--stride N] [--workers N] [--reuse]
    .venv/bin/python bench/calibration.py --board both [--seeds 3 5 7] [--frames 40]

Without PROJECT a demo project is generated in a temporary folder first (not timed). --reuse (with a
calibrated PROJECT) takes the stored detections and times the solves only, the plain loop solving from the
same corners. --board both measures accuracy, not speed: the same board path through a pair of the demo
rig's cameras (demo resolution) is rendered as the chequerboard and as the ChArUco board on the same
squares, and each is detected, solved and scored against the true cameras side by side (ChArUco twice:
on all its usable views, and on just the chequerboard's usable views).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.demo.scoring.calibration import score_cameras  # noqa: E402
from app.jobs.base import JobContext  # noqa: E402
from app.jobs.calibrate import Settings, detect_all, project_sources, solve  # noqa: E402
from capture.project import Project  # noqa: E402
from capture.rig import Board  # noqa: E402
from capture.synthetic import calibration_footage as cf  # noqa: E402
from geometry.board import board_points  # noqa: E402


def plain_opencv(sources, cols: int, rows: int, square: float, pairs, stride: int,
                 found: dict[str, dict[int, np.ndarray]] | None = None) -> tuple[float, float, int]:
    """The textbook loop: detect every frame in turn (unless `found` is given), calibrate each camera,
    then each pair."""
    from capture.media import VideoReader

    t0 = time.perf_counter()
    frames = 0
    if found is not None:
        return 0.0, plain_solve(found, sources, cols, rows, square, pairs), 0
    found = {}
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    for s in sources:
        found[s.name] = {}
        with VideoReader(s.video) as r:
            for i in range(0, len(r), stride):
                gray = cv2.cvtColor(r.frame(i), cv2.COLOR_BGR2GRAY)
                ok, c = cv2.findChessboardCorners(gray, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                                  | cv2.CALIB_CB_NORMALIZE_IMAGE)
                if ok:
                    found[s.name][i + s.offset] = cv2.cornerSubPix(gray, c, (5, 5), (-1, -1), crit).reshape(-1, 2)
                frames += 1
    t_detect = time.perf_counter() - t0
    return t_detect, plain_solve(found, sources, cols, rows, square, pairs), frames


def plain_solve(found: dict[str, dict[int, np.ndarray]], sources, cols: int, rows: int, square: float,
                pairs) -> float:
    """Seconds for calibrateCamera per camera and stereoCalibrate per pair on up to 40 views each."""
    obj = board_points(cols, rows, square).astype(np.float32)
    t1 = time.perf_counter()
    K, D = {}, {}
    for s in sources:
        views = list(found[s.name].values())[:40]
        if len(views) < 4:
            continue
        _, K[s.name], D[s.name], _, _ = cv2.calibrateCamera([obj] * len(views), views, s.size, None, None)
    for a, b in pairs:
        common = sorted(set(found.get(a, {})) & set(found.get(b, {})))[:40]
        if a in K and b in K and len(common) >= 3:
            cv2.stereoCalibrate([obj] * len(common), [found[a][f] for f in common], [found[b][f] for f in common],
                                K[a], D[a], K[b], D[b], sources[0].size, flags=cv2.CALIB_FIX_INTRINSIC)
    return time.perf_counter() - t1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("project", nargs="?")
    ap.add_argument("--size", default="tiny", choices=("tiny", "demo", "full"))
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--reuse", action="store_true", help="PROJECT's stored detections: time the solves only")
    ap.add_argument("--board", choices=("both",), help="compare chequerboard and ChArUco accuracy instead")
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 5, 7], help="rigs and board paths (--board)")
    ap.add_argument("--frames", type=int, default=40, help="frames per camera (--board)")
    args = ap.parse_args()
    if args.board:
        return compare_boards(args.seeds, args.frames)
    if args.reuse:
        return solve_only(Project.open(args.project))
    if args.project:
        project = Project.open(args.project)
    else:
        from capture.synthetic import generate

        project = generate(Path(tempfile.mkdtemp(prefix="bench-calib-")) / "demo", size=args.size)
    b = project.config.board
    sources = project_sources(project)
    pairs = [tuple(p) for p in project.config.rig.pairs]
    ctx = JobContext()

    t0 = time.perf_counter()
    det = detect_all(ctx, sources, b.inner_cols, b.inner_rows, stride=args.stride, workers=args.workers)
    t_detect = time.perf_counter() - t0
    n = sum(len(v) for v in det.corners.values())
    t1 = time.perf_counter()
    solve(ctx, sources, det, b.inner_cols, b.inner_rows, b.square_mm, pairs)
    t_solve = time.perf_counter() - t1

    p_detect, p_solve, p_frames = plain_opencv(sources, b.inner_cols, b.inner_rows, b.square_mm, pairs,
                                               args.stride)
    ours_fps, plain_fps = n / t_detect, p_frames / p_detect
    print(f"frames: ours {n}, plain {p_frames} ({len(sources)} cameras)")
    print(f"detection: ours {ours_fps:.1f} frames/s, plain single-threaded OpenCV {plain_fps:.1f} frames/s, "
          f"ratio {ours_fps / plain_fps:.2f}x")
    print(f"solve: ours {t_solve:.2f} s (intrinsics + pairs + robust joint refinement), plain {p_solve:.2f} s "
          f"(calibrateCamera + stereoCalibrate), ratio {p_solve / t_solve:.2f}x")
    print(f"total: ours {t_detect + t_solve:.2f} s, plain {p_detect + p_solve:.2f} s, "
          f"ratio {(p_detect + p_solve) / (t_detect + t_solve):.2f}x")
    return 0


def solve_only(project: Project) -> int:
    """Solve times from the stored detections: ours (intrinsics + pairs + joint) against the plain loop."""
    from app.jobs.calibrate import load_detections

    b = project.config.board
    sources = project_sources(project)
    pairs = [tuple(p) for p in project.config.rig.pairs]
    det = load_detections(project, sources)
    found = {n: {f: c for f, c in zip(det.frames, cs) if c is not None} for n, cs in det.corners.items()}
    t1 = time.perf_counter()
    solve(JobContext(), sources, det, b.inner_cols, b.inner_rows, b.square_mm, pairs,
          max_views=int(Settings.for_project(project).max_views))
    t_solve = time.perf_counter() - t1
    p_solve = plain_solve(found, sources, b.inner_cols, b.inner_rows, b.square_mm, pairs)
    print(f"solve: ours {t_solve:.2f} s (intrinsics + pairs + robust joint refinement), plain {p_solve:.2f} s "
          f"(calibrateCamera + stereoCalibrate), ratio {p_solve / t_solve:.2f}x")
    return 0


def compare_boards(seeds: list[int], n_frames: int) -> int:
    """Print the demo rig's calibration errors (fx/fy %, cx/cy px, baseline mm, rotation deg, RMS px, corner
    error px, each with the reported σ where there is one) for the chequerboard and the ChArUco board on the
    same footage, per seed, and the ratios ChArUco / chequerboard of their means over seeds."""
    rows: dict[str, list[dict[str, float]]] = {}
    for seed in seeds:
        cams, R, t, pairs = demo_pair_path(seed, n_frames)
        cb = cf.board_trial(cams, cf.detect_footage(cams, R, t, Board()), Board(), pairs)
        found = cf.detect_footage(cams, R, t, Board(), charuco=cf.charuco_of(Board()))
        for name, trial in (("chequerboard", cb), ("charuco", cf.board_trial(cams, found, Board(), pairs)),
                            ("charuco, same views", cf.board_trial(cams, found, Board(), pairs, only=cb.usable))):
            row = trial_scores(cams, trial)
            rows.setdefault(name, []).append(row)
            print(f"seed {seed:3d} {name:20s} " + "  ".join(f"{k} {v:.3g}" for k, v in row.items()), flush=True)
    keys = list(rows["chequerboard"][0])
    mean = {name: {k: float(np.mean([r[k] for r in rs])) for k in keys} for name, rs in rows.items()}
    print(f"mean over seeds {seeds}:")
    for name, m in mean.items():
        ratio = "  ".join(f"{k} {m[k] / mean['chequerboard'][k]:.2f}x" for k in keys
                          if not k.startswith(("views", "partial")) and mean["chequerboard"][k] > 0)
        print(f"  {name:20s} " + "  ".join(f"{k} {v:.3g}" for k, v in m.items()))
        print(f"  {'':20s} ratio to chequerboard: {ratio}")
    return 0


def demo_pair_path(seed: int, n_frames: int) -> tuple:
    """The demo rig's true cameras A_left and A_centre (demo resolution) and a board path through them."""
    from capture.rig import dyadic_rig
    from capture.synthetic.rig import SIZES, make_cameras, seats

    rig = dyadic_rig(SIZES["demo"].width, SIZES["demo"].height, ("A",))
    rng = np.random.default_rng(seed)
    cams = make_cameras(rig, SIZES["demo"], rng)
    cams = {n: cams[n] for n in ("A_left", "A_centre")}
    R, t = cf.rig_trajectory(rng, n_frames, 8, *seats(rig)["A"], Board(), list(cams.values()))
    return cams, R, t, [("A_left", "A_centre")]


def trial_scores(cams: dict, trial: cf.BoardTrial) -> dict[str, float]:
    """A trial's errors against the true cameras, in the units of the acceptance (%, px, mm, deg)."""
    sol = trial.solution
    s = score_cameras(cams, sol)
    pair = next(iter(sol.pairs.values()))
    fx_sd = max(sol.std[n].get(k, 0.0) / sol.cameras[n].K[i, i] for n in sol.cameras for i, k in ((0, "fx"), (1, "fy")))
    return {"fxfy_%": 100 * s["fx_rel_err_max"], "fxfy_sd_%": 100 * fx_sd, "cxcy_px": s["cxcy_err_px_max"],
            "cxcy_sd_px": max(sol.std[n].get(k, 0.0) for n in sol.cameras for k in ("cx", "cy")),
            "baseline_mm": s["baseline_err_mm_max"], "baseline_sd_mm": pair.baseline_std_mm,
            "rotation_deg": s["rotation_err_deg_max"], "rotation_sd_deg": pair.rotation_std_deg,
            "rms_px": s["rms_px_max"], "corner_px": float(np.median(trial.corner_err_px)),
            "views": float(sum(sol.views_used.values())), "partial": float(trial.partial_views)}


if __name__ == "__main__":
    raise SystemExit(main())
