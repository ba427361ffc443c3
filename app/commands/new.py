"""`headpose new DIR`: create an empty project with the thesis' dyadic rig (2 subjects x 3 cameras)."""

from __future__ import annotations

import argparse

from app.commands._common import emit_json

COMMAND = "new"
HELP = "create a new, empty project folder (thesis rig template: 2 subjects x 3 portrait cameras)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="folder to create the project in")
    p.add_argument("--name", help="project name (default: the folder name)")
    p.add_argument("--fps", default="59.94", help="frame rate (SMPTE: 23.976 24 25 29.97 30 50 59.94 60)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    from capture.project import Project
    from capture.rig import dyadic_rig

    rig = dyadic_rig()
    rig.fps = args.fps
    rig.drop_frame = args.fps in ("29.97", "59.94")
    project = Project.create(args.dir, rig, name=args.name)
    if args.json:
        emit_json({"project": str(project.root.resolve())})
    else:
        print(f"created project {project.name!r} at {project.root}")
    return 0
