"""`headpose annotate import|auto|accept PROJECT --take T --camera C ...`: a stream's training annotations."""

from __future__ import annotations

import argparse

from app.commands._common import cli_context, emit_json, nonneg_int, open_project, positive_int

COMMAND = "annotate"
HELP = "add annotations to a stream: import landmark files, propose generic landmarks, accept proposals"
WRITES = True  # every form adds journalled annotations: it runs holding the project lock


def _stream_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--take", required=True, help="take name")
    p.add_argument("--camera", required=True, help="camera name")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="annotate_command", required=True)
    i = sub.add_parser("import", help="one .pts/.ljson per frame (frame = last integer in the name) as annotations")
    _stream_args(i)
    i.add_argument("--landmarks", required=True, help="glob of .pts or .ljson files (quote it)")
    a = sub.add_parser("auto", help="propose generic landmarks on N frames spread over the stream's appearance")
    _stream_args(a)
    a.add_argument("--frames", type=positive_int, required=True, help="how many frames to propose")
    a.add_argument("--seed", type=nonneg_int, default=0, help="k-means seed (default 0)")
    a.add_argument("--samples", type=positive_int, default=300, help="frames sampled for faces (default 300)")
    c = sub.add_parser("accept", help="accept auto annotations as they are (all of the stream, or --frame)")
    _stream_args(c)
    c.add_argument("--frame", type=nonneg_int, action="append",
                   help="take-clock frame (repeat); default: every auto one")


def run(args: argparse.Namespace) -> int:
    from app.jobs import annotate as job

    project = open_project(args.project)
    ctx, bar = cli_context(quiet=args.json)
    try:
        if args.annotate_command == "import":
            out = job.import_landmarks(ctx, project, args.take, args.camera, args.landmarks)
        elif args.annotate_command == "auto":
            out = job.propose(ctx, project, args.take, args.camera, args.frames, args.seed, args.samples)
        else:
            out = job.accept_auto(project, args.take, args.camera, args.frame)
    finally:
        if bar:
            bar.close()
        project.close()
    if args.json:
        emit_json(out)
        return 0
    verb = {"import": "imported", "auto": "proposed (kind auto)", "accept": "accepted"}[args.annotate_command]
    print(f"{verb} {len(out['frames'])} frames of {args.take}/{args.camera}: {out['frames']}")
    return 0
