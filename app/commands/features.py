"""`headpose features AUDIO --kind logfbank|mfcc|energy|f0 --out FILE.npy`: speech features at the motion rate."""

from __future__ import annotations

import argparse
import sys

from app.commands._common import add_force, bounded, check_output, emit_json, existing_file

COMMAND = "features"
HELP = "extract speech features (one frame per 59.94 video frame) from an audio file"
KINDS = ("logfbank", "mfcc", "energy", "f0")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("audio", type=existing_file,
                   help="WAV/FLAC file (any rate; resampled to 16 kHz, channels down-mixed)")
    p.add_argument("--kind", choices=KINDS, default="logfbank")
    p.add_argument("--preset", choices=("thesis", "greenwood2018"), default="thesis")
    p.add_argument("--out", required=True, help="output .npy (frames x dims, float32)")
    p.add_argument("--frames", type=bounded(int, 1, 10**8), default=None,
                   help="emit exactly this many frames (the take's video)")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from learning.features import audio as A
    from learning.features.f0 import yin_f0
    from learning.features.io import load_audio

    check_output(args.out, [args.audio], force=args.force)
    from capture.media import wav_truncation_warning

    a = load_audio(args.audio)
    if truncated := wav_truncation_warning(args.audio):
        print(f"headpose: warning: {args.audio}: {truncated}", file=sys.stderr)
    for m in a.messages:
        print(f"headpose: note: {m}", file=sys.stderr)
    cfg = A.preset(args.preset)
    fn = {"logfbank": A.logfbank, "mfcc": A.mfcc, "energy": A.rms_energy, "f0": yin_f0}[args.kind]
    t0 = time.perf_counter()
    feat = fn(a.samples, cfg, args.frames)
    elapsed = max(time.perf_counter() - t0, 1e-9)
    np.save(args.out, np.asarray(feat, np.float32))
    out = {"out": args.out, "kind": args.kind, "preset": args.preset, "frames": int(feat.shape[0]),
           "dims": int(feat.shape[1]), "fps": "59.94", "duration_s": a.duration_s,
           "realtime_factor": a.duration_s / elapsed, "notes": a.messages}
    if args.json:
        emit_json(out)
    else:
        print(f"{out['frames']} frames x {out['dims']} {args.kind} -> {args.out} "
              f"({out['realtime_factor']:.0f}x real time)")
    return 0
