"""`headpose calibrate`: calibrate a project's rig from its footage, or standalone cameras from files.

    headpose calibrate PROJECT [--json]
    headpose calibrate --camera NAME=GLOB_OR_VIDEO ... --board COLSxROWS --square MM [--pairs A-B,...]
                       [--out FILE.yaml|.toml] [--json]
"""

from __future__ import annotations

import argparse

from app.commands._common import (
    add_force,
    check_output,
    emit,
    emit_json,
    open_project,
    positive_float,
    positive_int,
    run_job,
    run_stage,
)

COMMAND = "calibrate"
WRITES = True  # with a PROJECT (the standalone form has none, so no lock)
HELP = "chequerboard calibration: intrinsics, stereo pairs and the joint rig (project or standalone files)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", nargs="?", help="project folder (omit for the standalone form with --camera)")
    p.add_argument("--camera", action="append", default=[], metavar="NAME=GLOB_OR_VIDEO",
                   help="standalone: a camera's footage (quoted image glob, image folder or video); repeat")
    p.add_argument("--board", metavar="COLSxROWS", help="standalone: INNER-corner counts, e.g. 9x6")
    p.add_argument("--square", type=positive_float, metavar="MM", help="standalone: square side in mm")
    p.add_argument("--board-type", choices=("chessboard", "charuco"), default="chessboard",
                   help="standalone: charuco = ArUco markers in the white squares (partial views count); "
                   "--board then gives the SQUARES, e.g. 10x6")
    p.add_argument("--marker", type=positive_float, metavar="MM", help="standalone charuco: marker side in mm")
    p.add_argument("--dictionary", default="DICT_4X4_50", help="standalone charuco: OpenCV ArUco dictionary")
    p.add_argument("--pairs", metavar="A-B,...", help="stereo pairs (standalone default: consecutive cameras)")
    p.add_argument("--out", metavar="FILE", help="also write .yaml/.yml/.xml (per camera) or .toml (rig)")
    p.add_argument("--import", dest="import_file", metavar="FILE",
                   help="project: store cameras from a .yaml/.toml file instead of solving")
    p.add_argument("--stride", type=positive_int, help="detect in every N-th frame (default 1)")
    p.add_argument("--max-views", type=positive_int, help="views per camera / pair in the solve (default 30)")
    p.add_argument("--fix-aspect", action="store_true", help="keep fy = fx")
    p.add_argument("--skew", action="store_true", help="estimate skew (default: zero)")
    p.add_argument("--dist-terms", type=int, choices=(0, 1, 2, 4, 5),
                   help="distortion terms: 4 = k1 k2 p1 p2 (default), 1 = k1 only (long lenses), 5 adds k3")
    p.add_argument("--workers", type=positive_int, help="detection processes (default: all cores)")
    p.add_argument("--resolve", action="store_true",
                   help="project: re-solve from the stored detections (after excluding views)")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _option_flags(args: argparse.Namespace) -> dict:
    """The solver options (geometry.calibrate.CalibOptions fields) the flags set."""
    kw: dict = {}
    if args.fix_aspect:
        kw["fix_aspect"] = True
    if args.skew:
        kw["zero_skew"] = False
    if args.dist_terms is not None:
        kw["dist_terms"] = args.dist_terms
    return kw


def parse_board(text: str | None):
    """'9x6' -> (9, 6) (InputError otherwise)."""
    from geometry.errors import InputError

    try:
        cols, rows = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise InputError(f"--board {text!r} is not COLSxROWS", hint="give inner-corner counts, e.g. --board 9x6") \
            from None
    if min(cols, rows) < 2:
        raise InputError(f"--board {text!r}: a board needs at least 2 x 2 inner corners")
    return cols, rows


def parse_pairs(text: str | None, names: list[str]) -> list[tuple[str, str]]:
    """'A-B,B-C' -> [(A, B), (B, C)]; default: consecutive cameras."""
    from geometry.errors import InputError

    if not text:
        return list(zip(names[:-1], names[1:]))
    out = []
    for item in text.split(","):
        a, sep, b = item.strip().partition("-")
        if not sep or a not in names or b not in names or a == b:
            raise InputError(f"--pairs: {item!r} is not A-B of two --camera names",
                             hint=f"cameras are {', '.join(names)}")
        out.append((a, b))
    return out


def run(args: argparse.Namespace) -> int:
    from geometry.errors import InputError

    if args.out:
        args.out = str(check_output(args.out, [args.import_file, *(c.partition("=")[2] for c in args.camera)],
                                    force=args.force))
    if args.project and args.camera:
        raise InputError("give either a PROJECT or --camera footage, not both")
    if args.project:
        project = open_project(args.project)
        if args.import_file:
            return _import(project, args)
        out = _project_form(project, args)
    else:
        out = _standalone(args)
    return emit(args, out, _print)


def _project_form(project, args: argparse.Namespace) -> dict:
    """The project form: the calibration stage's run with the flags over the project's settings."""
    from app.jobs.calibrate import Settings

    st = Settings.for_project(project, stride=args.stride, workers=args.workers, max_views=args.max_views,
                              reuse_detections=args.resolve or None, **_option_flags(args))
    res = run_stage("calibrate", project, st, quiet=args.quiet or False)
    if args.out:
        from capture.calibration_io import write_any
        from capture.calibration_store import load_cameras

        b = project.config.board  # (a YAML set is one file per camera, named from --out: written in place)
        write_any(args.out, load_cameras(project.store), {n: c["rms"] for n, c in res.cameras.items()},
                  (b.inner_cols, b.inner_rows, b.square_mm))
    return res.to_json()


def _standalone(args: argparse.Namespace) -> dict:
    """The standalone form: cameras calibrated from files given on the command line (no project)."""
    from dataclasses import replace

    from app.jobs import calibrate as job
    from geometry.calibrate import CalibOptions
    from geometry.errors import InputError

    if not args.camera:
        raise InputError("nothing to calibrate", hint="give a PROJECT folder, or --camera NAME=FILES "
                         "(repeat per camera) with --board COLSxROWS --square MM")
    if args.board is None or args.square is None:
        raise InputError("the standalone form needs --board COLSxROWS (inner corners) and --square MM")
    cols, rows = parse_board(args.board)
    charuco = None
    if args.board_type == "charuco":
        from geometry.board import Charuco

        if args.marker is None:
            raise InputError("--board-type charuco needs --marker MM (the ArUco marker side)")
        cols, rows = cols - 1, rows - 1
        charuco = Charuco(cols, rows, float(args.square), float(args.marker), args.dictionary)
        charuco.board()  # a clear error now for a bad dictionary or marker size
    sources = []
    for spec in args.camera:
        name, sep, where = spec.partition("=")
        if not sep or not name or not where:
            raise InputError(f"--camera {spec!r} is not NAME=GLOB_OR_VIDEO")
        sources.append(job.source_from_spec(name, where))
    names = [s.name for s in sources]
    if len(set(names)) != len(names):
        raise InputError("--camera names must be unique")
    pairs = parse_pairs(args.pairs, names)
    for a, b in pairs:
        sa, sb = sources[names.index(a)], sources[names.index(b)]
        if sa.count != sb.count:
            raise InputError(f"pair {a}-{b}: {sa.count} frames of {a} but {sb.count} of {b}",
                             path=sb.where(), hint="a pair needs the same moments in both cameras "
                             "(matching image lists or synchronised videos)")
    sol, det = run_job(job.calibrate_sources, sources, cols, rows, float(args.square), pairs,
                       options=replace(CalibOptions(), **_option_flags(args)), stride=args.stride or 1,
                       max_views=args.max_views or 30, workers=args.workers, charuco=charuco,
                       quiet=args.quiet or False)
    if args.out:
        from capture.calibration_io import write_any

        write_any(args.out, sol.cameras, sol.rms_px, (cols, rows, float(args.square)))
    return job.summary(sol, det)


def _import(project, args: argparse.Namespace) -> int:
    """Store cameras read from a calibration file as the project's calibration."""
    import cv2

    from capture.calibration_io import read_any
    from capture.calibration_store import save_cameras
    from geometry.errors import InputError

    try:
        cams = read_any(args.import_file)
    except InputError:
        raise
    except (ValueError, KeyError, TypeError, IndexError, AttributeError, SystemError, cv2.error) as e:
        raise InputError(f"not a calibration file ({type(e).__name__}: {e})", path=args.import_file,
                         hint="give an OpenCV .yaml/.yml/.xml or a rig .toml written by headpose calibrate") from None
    rig_names = project.config.rig.camera_names()
    unknown = [n for n in cams if n not in rig_names]
    if unknown:
        raise InputError(f"cameras {unknown} are not in the rig", path=args.import_file,
                         hint=f"rename them to the rig's cameras: {', '.join(rig_names)}")
    with project.store.transaction() as f:
        cal_id = save_cameras(f, cams, provenance={"imported": project.relative(args.import_file)})
    if args.json:
        emit_json({"imported": sorted(cams), "calibration_id": cal_id})
    else:
        print(f"imported {', '.join(sorted(cams))} as calibration {cal_id}")
    return 0


def _print(out: dict) -> None:
    """Human-readable results table."""
    print(f"{'camera':<12} {'fx':>9} {'fy':>9} {'cx':>8} {'cy':>8} {'k1':>8} {'rms px':>7} {'used':>5} {'rejected':>8}")
    for name, c in out["cameras"].items():
        print(f"{name:<12} {c['fx']:9.2f} {c['fy']:9.2f} {c['cx']:8.2f} {c['cy']:8.2f} {c['dist'][0]:8.4f} "
              f"{c['rms']:7.3f} {c['views_used']:5d} {len(c['views_rejected']):8d}")
    for key, p in out["pairs"].items():
        t = p["T"]
        print(f"pair {key}: baseline {sum(v * v for v in t) ** 0.5:.2f} mm, T = [{t[0]:.2f}, {t[1]:.2f}, "
              f"{t[2]:.2f}] mm, rms {p['rms']:.3f} px")
