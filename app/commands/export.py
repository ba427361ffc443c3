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
    from app.jobs.export import export_landmarks

    project = open_project(args.project, replay=False)   # read-only: never writes the store
    try:
        out = export_landmarks(project, args.take, args.camera, args.out, force=args.force)
    finally:
        project.close()
    if args.json:
        emit_json(out)
        return 0
    counts = ", ".join(f"{k} {v}" for k, v in sorted(out["status_counts"].items()))
    print(f"wrote {out['frames']} frames x {out['points']} points to {out['out']} ({counts})")
    return 0
