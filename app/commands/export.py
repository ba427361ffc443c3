"""`headpose export landmarks PROJECT --take T --camera C --out FILE.npz|.csv [--force]`."""

from __future__ import annotations

import argparse

from app.commands._common import emit_json, open_project

COMMAND = "export"
HELP = "export a stream's per-frame 2D landmarks, status and fit error (.npz for code, .csv for spreadsheets)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="export_command", required=True)
    lm = sub.add_parser("landmarks", help="a tracked stream's landmarks (T x M x 2 px, NaN where no shape)")
    lm.add_argument("project", help="project folder")
    lm.add_argument("--take", required=True, help="take name")
    lm.add_argument("--camera", required=True, help="camera name")
    lm.add_argument("--out", required=True, help="FILE.npz or FILE.csv")
    lm.add_argument("--force", action="store_true", help="overwrite an existing file")
    lm.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from app.commands._common import check_output
    from app.jobs.export import export_landmarks
    from capture.outputs import atomic_output

    project = open_project(args.project, read_only=True)   # read-only: never writes the project
    try:
        path = check_output(args.out, [], force=args.force, what="export file")
        if path.suffix.lower() not in (".npz", ".csv"):
            from geometry.errors import InputError

            raise InputError(f"unknown export format {path.suffix or '(none)'!r}", path=path,
                             hint="name the file .npz (for code) or .csv (for spreadsheets)")
        project.store = project.with_pending_edits()  # pending edits shown, never written to the project
        with atomic_output(path) as tmp:
            out = export_landmarks(project, args.take, args.camera, str(tmp), force=True)
        out["out"] = str(path)
    finally:
        project.close()
    if args.json:
        emit_json(out)
        return 0
    counts = ", ".join(f"{k} {v}" for k, v in sorted(out["status_counts"].items()))
    print(f"wrote {out['frames']} frames x {out['points']} points to {out['out']} ({counts})")
    return 0
