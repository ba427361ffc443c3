"""`headpose track PROJECT`: track every camera stream with its AAM (local processes or a Dask cluster)."""

from __future__ import annotations

import argparse

from app.commands._common import emit, open_project, positive_int, run_stage

COMMAND = "track"
WRITES = True
HELP = ("track every camera stream of a project with its AAM (statuses, fit errors to the store), then recover "
        "lost frames from the subject's other calibrated views")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--take", action="append", help="only this take (repeatable)")
    p.add_argument("--camera", action="append", help="only this camera (repeatable)")
    p.add_argument("--workers", type=positive_int, help="local worker processes (default: settings, 1)")
    p.add_argument("--scheduler", help="dask.distributed scheduler address, e.g. tcp://host:8786, or local:N "
                   "(a LocalCluster of N worker processes for this run)")
    p.add_argument("--overwrite-edits", action="store_true", help="also re-track annotated/corrected frames")
    p.add_argument("--no-cross-view", dest="cross_view", action="store_false", default=None,
                   help="skip recovering lost frames from the other views ([stages.track] cross_view)")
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
    from app.jobs.track import Settings

    project = open_project(args.project)
    refuse_changed_media(project, args.take, args.camera)
    st = Settings.for_project(project, takes=args.take, cameras=args.camera, workers=args.workers,
                              scheduler=args.scheduler, overwrite_edits=args.overwrite_edits or None,
                              cross_view=args.cross_view)
    res = run_stage("track", project, st)
    return emit(args, res, _print, code=0 if not res.errors else 1)


def _print(res) -> None:
    """Per stream counts and speed, then the streams that failed."""
    for s in res.streams:
        print(f"{s['take']}/{s['camera']}: {s['frames']} frames  tracked {s['tracked']}  uncertain "
              f"{s['uncertain']}  failed {s['failed']}  no face {s['no_face']}  {s['frames_per_s']:.0f} frames/s")
    for e in res.errors:
        print(f"{e['take']}/{e['camera']}: error: {e['error']}")
    cv = res.cross_view
    if "skipped" in cv:
        print(f"cross-view recovery skipped: {cv['skipped']}")
    for s in cv.get("streams", []):
        if s["tried"]:
            print(f"{s['take']}/{s['camera']}: cross-view recovered {s['recovered']} of {s['tried']} lost frames")
