"""`headpose track PROJECT`: track every camera stream with its AAM (local processes or a Dask cluster)."""

from __future__ import annotations

import argparse

from app.commands._common import cli_context, emit_json, open_project, positive_int

COMMAND = "track"
WRITES = True
HELP = "track every camera stream of a project with its AAM (statuses, fit errors to the store)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--take", action="append", help="only this take (repeatable)")
    p.add_argument("--camera", action="append", help="only this camera (repeatable)")
    p.add_argument("--workers", type=positive_int, default=1, help="local worker processes (default 1)")
    p.add_argument("--scheduler", help="dask.distributed scheduler address, e.g. tcp://host:8786")
    p.add_argument("--overwrite-edits", action="store_true", help="also re-track annotated/corrected frames")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def refuse_changed_media(project, takes: list[str] | None, cameras: list[str] | None) -> None:
    """Refuse to track a camera file that is missing or differs from the one imported (as `info` reports)."""
    from capture.ingest import check_media
    from geometry.errors import InputError

    for prob in check_media(project):
        cam = prob.get("camera")
        if cam and (not takes or prob["take"] in takes) and (not cameras or cam in cameras):
            raise InputError(f"{prob['problem']} media of {prob['take']}/{cam}", path=prob["path"],
                             hint=prob["hint"] if prob["problem"] == "missing" else
                             f"relink the imported file with `headpose relink {project.root} --take {prob['take']} "
                             f"--stream {cam} FILE`, or accept this one with --force")


def run(args: argparse.Namespace) -> int:
    from app.jobs.track import track_project

    project = open_project(args.project)
    refuse_changed_media(project, args.take, args.camera)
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
