"""`headpose reconstruct PROJECT [--take T] [--json]`: triangulate, separate head pose, fit the shape model."""

from __future__ import annotations

import argparse

from app.commands._common import emit, open_project, positive_float, run_stage

COMMAND = "reconstruct"
WRITES = True
HELP = "triangulate tracked landmarks, separate head pose from deformation, fit the shape PCA"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--take", action="append", help="take to reconstruct (repeatable; default: all)")
    p.add_argument("--reference", help="neutral span START:END in the first take (default: settings / auto)")
    p.add_argument("--stable", help="comma-separated stable point indices "
                   "(default: settings, else 27,28,29,30,36,39,42,45)")
    p.add_argument("--smooth-hz", type=positive_float, help="zero-phase low-pass cut-off in Hz (default off)")
    p.add_argument("--export", choices=("csv", "bvh", "c3d"), action="append",
                   help="also write exports/<take>_<subject>.<ext> (repeatable)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")


def _overrides(args: argparse.Namespace, project) -> dict:
    """Settings given on the command line, for every subject."""
    from geometry.errors import InputError

    out: dict = {}
    subjects = [s.name for s in project.config.rig.subjects]
    if args.reference:
        try:
            a, b = (int(v) for v in args.reference.split(":"))
        except ValueError:
            raise InputError(f"--reference {args.reference!r} is not START:END") from None
        take = (args.take or list(project.config.takes))[0]
        out["reference"] = {s: {"take": take, "start": a, "stop": b} for s in subjects}
    if args.stable:
        try:
            idx = [int(v) for v in args.stable.split(",")]
        except ValueError:
            raise InputError(f"--stable {args.stable!r} is not a comma-separated list of indices") from None
        out["stable"] = dict.fromkeys(subjects, idx)
    if args.smooth_hz:
        out["smoothing_hz"] = args.smooth_hz
    return out


def run(args: argparse.Namespace) -> int:
    from app.jobs.reconstruct import Settings

    project = open_project(args.project)
    rep = run_stage("reconstruct", project, Settings.for_project(project, takes=args.take,
                                                                 **_overrides(args, project))).to_json()
    if args.export:
        from capture.motion_export import export_project

        rep["exports"] = [str(p) for p in export_project(project, args.export, takes=args.take)]
    return emit(args, rep, _print)


def _print(rep: dict) -> None:
    """The report as text: per take and subject, then per subject."""
    for take, subjects in rep["takes"].items():
        for s, r in subjects.items():
            pose = r["pose"]
            print(f"{take} {s}: reprojection {r['reproj_err_px_mean']:.2f} px mean, "
                  f"{r['reproj_err_px_p95']:.2f} px p95; {r['points']['reconstructed']}/{r['points']['points']} "
                  f"points, {r['points']['single_view']} seen by one view only; "
                  f"{r['frames']['no_pose']} frames without pose")
            print("   " + "  ".join(f"{k} [{v['min']:.1f}, {v['max']:.1f}] mean {v['mean']:.1f} sd {v['std']:.1f}"
                                    for k, v in pose.items() if v["min"] is not None and k.endswith("deg")))
    for s, r in rep["subjects"].items():
        span = r["reference_span"]
        print(f"subject {s}: reference {span['take']} {span['start']}:{span['stop']}, stable {r['stable_points']}, "
              f"PCA {r['pca_components']} components keep {100 * (r['pca_variance_kept'] or 0):.1f}% "
              f"(RMS {r['pca_reconstruction_rms_mm'] or float('nan'):.2f} mm)")
    for p in rep.get("exports", []):
        print(f"wrote {p}")
