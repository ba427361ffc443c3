"""`headpose import PROJECT --take NAME --camera CAM=FILE ... [--audio SUBJECT=FILE ...]`: bring a take in."""

from __future__ import annotations

import argparse
import sys

from app.commands._common import emit, open_project, run_stage
from geometry.errors import InputError

COMMAND = "import"
WRITES = True
HELP = "import a take's camera files and lavalier audio (probed, fingerprinted, synced by timecode / audio)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--take", required=True, help="take name, e.g. T01")
    p.add_argument("--camera", action="append", default=[], metavar="CAM=FILE", help="a camera's video file")
    p.add_argument("--audio", action="append", default=[], metavar="SUBJECT=FILE",
                   help="a subject's lavalier WAV, or a video file whose audio track is their voice")
    p.add_argument("--scene", default="", help="scene id, e.g. A-01-0184")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--copy", action="store_const", const="copy", dest="mode", help="copy files into media/")
    mode.add_argument("--link", action="store_const", const="link", dest="mode", help="link files into media/")
    p.add_argument("--replace", action="store_true", help="replace an existing take of this name")
    p.add_argument("--json", action="store_true", help="print the import report as JSON")


def parse_pairs(items: list[str], what: str) -> dict[str, str]:
    """['A=x.mov', ...] -> {'A': 'x.mov'}; a malformed item is a usage error naming it."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise InputError(f"--{what} expects NAME=FILE, got {item!r}")
        out[key] = value
    return out


def run(args: argparse.Namespace) -> int:
    from app.jobs.ingest import Settings

    cameras = parse_pairs(args.camera, "camera")
    if not cameras:
        raise InputError("give at least one --camera CAM=FILE")
    audio = parse_pairs(args.audio, "audio")
    project = open_project(args.project)
    st = Settings.for_project(project, take=args.take, cameras=cameras, audio=audio, mode=args.mode,
                              scene=args.scene, replace=args.replace)
    return emit(args, run_stage("ingest", project, st, quiet=args.json), _print)


def _print(report) -> None:
    """Offsets per stream, warnings on stderr."""
    print(f"imported take {report.take}")
    for cam, off in report.video_offsets.items():
        print(f"  {cam:<12} starts at frame {off}")
    for subj, off in report.audio_offsets_s.items():
        print(f"  audio {subj:<6} offset {off * 1000:8.2f} ms  (confidence {report.audio_confidence[subj]:.2f})")
    for w in report.warnings:
        print(f"warning: {w}", file=sys.stderr)
