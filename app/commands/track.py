"""`headpose track PROJECT`: track every camera stream with its AAM (local processes or a Dask cluster)."""

from __future__ import annotations

import argparse

from app.commands._common import cli_context, emit_json, open_project

COMMAND = "track"
HELP = "track every camera stream of a project with its AAM (statuses, fit errors to the store)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--take", action="append", help="only this take (repeatable)")
    p.add_argument("--camera", action="append", help="only this camera (repeatable)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--scheduler", help="dask.distributed scheduler address, e.g. tcp://host:8786")
    p.add_argument("--overwrite-edits", action="store_true", help="also re-track annotated/corrected frames")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from app.jobs.track import track_project

    project = open_project(args.project)
    ctx, bar = cli_context(quiet=False)
    try:
        summary = track_project(ctx, project, takes=args.take, cameras=args.camera, workers=args.workers,
                                scheduler=args.scheduler, overwrite_edits=args.overwrite_edits)
    finally:
        if bar:
            bar.close()
    if args.json:
        emit_json(summary)
        return 0 if not summary["errors"] else 1
    for s in summary["streams"]:
        print(f"{s['take']}/{s['camera']}: {s['frames']} frames  tracked {s['tracked']}  uncertain "
              f"{s['uncertain']}  failed {s['failed']}  no face {s['no_face']}  {s['frames_per_s']:.0f} frames/s")
    for e in summary["errors"]:
        print(f"{e['take']}/{e['camera']}: error: {e['error']}")
    return 0 if not summary["errors"] else 1
