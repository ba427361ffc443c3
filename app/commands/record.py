"""`headpose record PROJECT --take T --camera CAM=DEVICE ... --audio SUBJECT=DEVICE ... [--duration S]`."""

from __future__ import annotations

import argparse
import sys

from app.commands._common import emit, emit_json, nonneg_float, open_project, run_job
from geometry.errors import InputError

COMMAND = "record"
HELP = "record a take live from cameras and microphones (FFmpeg devices, or lavfi test sources)"


def WRITES(args: argparse.Namespace) -> bool:  # noqa: N802 - the CLI's per-module flag
    """The recording job holds the project lock itself (refusing at once, not after a wait)."""
    return False


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", nargs="?", help="project folder")
    p.add_argument("--take", help="take name, e.g. T01")
    p.add_argument("--camera", action="append", default=[], metavar="CAM=DEVICE",
                   help="a rig camera and its device: v4l2:/dev/video0, avfoundation:0, dshow:video=NAME, "
                        "lavfi:testsrc2=size=640x480:rate=30")
    p.add_argument("--audio", action="append", default=[], metavar="SUBJECT=DEVICE",
                   help="a subject's microphone: alsa:hw:1, pulse:default, lavfi:sine=frequency=440")
    p.add_argument("--duration", type=nonneg_float, default=None, help="seconds to record (default: until Ctrl-C)")
    p.add_argument("--codec", choices=("h264", "ffv1", "mjpeg", "rawvideo"),
                   help="codec for uncompressed device frames (default: settings, h264)")
    p.add_argument("--crf", type=int, help="H.264 quality (default 18)")
    p.add_argument("--scene", default="", help="scene id")
    p.add_argument("--replace", action="store_true", help="record again over an existing take of this name")
    p.add_argument("--recover", action="store_true", help="make a take of a recording that was cut short")
    p.add_argument("--list-devices", action="store_true", help="list this machine's cameras and microphones")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from app.commands.import_take import parse_pairs

    if args.list_devices:
        return _list(args)
    if not args.project or not args.take:
        raise InputError("give PROJECT and --take NAME (or --list-devices)")
    project = open_project(args.project)
    if args.recover:
        from app.jobs.record import recover

        return emit(args, recover(project, args.take, replace=args.replace), _print)
    from app.jobs.record import Settings
    from app.jobs.record import run as record

    st = Settings.for_project(project, take=args.take, cameras=parse_pairs(args.camera, "camera"),
                              audio=parse_pairs(args.audio, "audio"), duration_s=args.duration, codec=args.codec,
                              crf=args.crf, scene=args.scene, replace=args.replace or None)
    return emit(args, run_job(record, project, st, quiet=args.json), _print)


def _list(args: argparse.Namespace) -> int:
    """Print the devices this machine shows."""
    from capture.record.devices import list_devices

    devs = list_devices()
    if args.json:
        emit_json({"devices": devs})
    else:
        for d in devs:
            print(f"{d['kind']:<11} {d['device']:<45} {d['name']}")
    return 0


def _print(res) -> None:
    """Per stream: frames written / dropped, measured rate, sync residual; the disk rate; warnings."""
    print(f"recorded take {res.take}: {res.duration_s:.2f} s, {res.frames} frames, disk {res.disk_mb_per_s:.2f} MB/s")
    for cam, s in res.cameras.items():
        print(f"  {cam:<12} {s['frames']} frames, {s.get('dropped', 0)} dropped, {s.get('measured_fps', 0):.3f} fps, "
              f"sync residual {s['sync']['max_ms']:.1f} ms{_clap(s['sync'])}")
    for subj, s in res.audio.items():
        print(f"  audio {subj:<6} {s['seconds']:.3f} s, {s.get('dropped', 0)} blocks dropped, "
              f"sync residual {s['sync']['max_ms']:.1f} ms{_clap(s['sync'])}")
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)


def _clap(sync: dict) -> str:
    """', clap at 1.000 s (+0.0 ms)' when a clap was found in the stream."""
    if "clap_s" not in sync:
        return ""
    return f", clap at {sync['clap_s']:.3f} s ({sync['clap_residual_ms']:+.1f} ms)"
