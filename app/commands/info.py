"""`headpose info PROJECT`: rig, takes, utterances, per-stage status (and pose statistics)."""

from __future__ import annotations

import argparse
import sys

from app.commands._common import emit_json, open_project

COMMAND = "info"
HELP = "summarise a project: rig, takes, utterances, per-stage status, pose statistics"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from app.demo.truth import demo_truth
    from app.jobs.info import summarize

    project = open_project(args.project, read_only=True)  # read-only: never writes the project
    info = summarize(project, demo_truth(project))  # a demo's truth stands in for pose not yet reconstructed
    if args.json:
        emit_json(info)
        return 0
    rig = info["rig"]
    print(f"project  {info['name']}  ({info['project']})")
    print(f"rig      {rig['fps']} fps{' drop-frame' if rig['drop_frame'] else ''}, audio {rig['audio_rate_hz']} Hz")
    for s in rig["subjects"]:
        print(f"  subject {s['name']}: {', '.join(s['cameras'])}")
    print(f"  pairs: {', '.join(rig['pairs'])}")
    print(f"takes    {len(info['takes'])}")
    for name, t in info["takes"].items():
        print(f"  {name}: {t['frames']} frames, cameras {', '.join(t['cameras'])}")
    print(f"utterances {len(info['utterances'])}")
    for prob in info["media_problems"]:
        print(f"warning: {prob['problem']} media {prob['path']}\n  {prob['hint']}", file=sys.stderr)
    print("stages   " + ", ".join(f"{k}: {v}" for k, v in info["stages"].items()))
    tr = info.get("tracking")
    if tr:
        counts = ", ".join(f"{k} {n}" for k, n in tr["status_frames"].items() if n)
        print(f"tracking {len(tr['streams'])} streams, {tr['frames']} frames: {counts}")
    print_sources(info["summaries"])
    waiting = info.get("pending_edits")
    if waiting:
        print(f"warning: {waiting['records']} journalled edits are not applied to the store yet"
              f"{' (streams ' + ', '.join(waiting['streams']) + ')' if waiting['streams'] else ''}; the numbers "
              "above are those before them\n  open the project (GUI) or run a stage to apply them", file=sys.stderr)
    return 0


def print_sources(notes: dict) -> None:
    """Where the per-stream numbers came from: the stages' summaries, or a scan of the store."""
    used = [k for k, n in notes.items() if n["items"] and n["source"] != "store"]
    if used:
        print("numbers  from the summaries of " + ", ".join(used))
    for k, n in notes.items():
        if n.get("rescanned"):
            shown = ", ".join(n["rescanned"][:4]) + (f" and {len(n['rescanned']) - 4} more"
                                                     if len(n["rescanned"]) > 4 else "")
            print(f"  {k}: {len(n['rescanned'])} changed since it ran, read from the store: {shown}")
        if n.get("fell_back") and n["items"]:
            print(f"  {k}: fell back to scanning the store ({n['fell_back']})")
