"""`headpose animate PRED.npz --out CLIP.mp4 [--audio WAV] [--mesh FILE]`: the point-model animation of a pose."""

from __future__ import annotations

import argparse

from app.commands._common import add_force, check_output, emit_json, positive_float

COMMAND = "animate"
HELP = "render a prediction (or any pose + shape sequence) as the point-model animation, with its audio"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("motion", help=".npz from `headpose predict` (rotation / pose / pred:<utterance>)")
    p.add_argument("--out", required=True, help="animation .mp4 to write")
    p.add_argument("--audio", help="audio file to mux in (the utterance's speech)")
    p.add_argument("--mesh", help=".npz with vertices (M x 3 mm) and optional triangles (default: average face)")
    p.add_argument("--fps", type=positive_float, help="frame rate when the motion file does not carry one")
    p.add_argument("--utterance", help="which utterance of a corpus prediction (default: the first)")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from app.jobs.animate import animate
    from capture.outputs import atomic_output

    out = check_output(args.out, [args.motion, args.audio, args.mesh], force=args.force)
    with atomic_output(out) as tmp:
        info = animate(args.motion, tmp, audio=args.audio, mesh=args.mesh, fps=args.fps, utterance=args.utterance)
    info["path"] = str(out)
    if args.json:
        emit_json(info)
    else:
        print(f"wrote {info['frames']} frames ({info['duration_s']:.2f} s) to {info['path']}")
    return 0
