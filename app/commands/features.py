"""`headpose features AUDIO --kind logfbank|mfcc|energy|f0 --fps RATE --out FILE.npy`: features at the motion rate."""

from __future__ import annotations

import argparse
import sys
from fractions import Fraction

from app.commands._common import add_force, check_output, emit_json, existing_file
from capture.outputs import atomic_output
from capture.rates import RATES, THESIS_RATE

COMMAND = "features"
HELP = f"extract speech features (one frame per video frame, {THESIS_RATE} fps unless --fps) from an audio file"
KINDS = ("logfbank", "mfcc", "energy", "f0")  # learning.features.extract.EXTRACTORS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("audio", type=existing_file,
                   help="WAV/FLAC/MP3 or a video with sound (any rate; resampled to 16 kHz, down-mixed)")
    p.add_argument("--kind", choices=KINDS, default="logfbank")
    p.add_argument("--preset", choices=("thesis", "greenwood2018"), default="thesis")
    p.add_argument("--out", required=True, help="output .npy (frames x dims, float32)")
    p.add_argument("--fps", default=THESIS_RATE, help="video frame rate: window 2 frames, hop 1 frame "
                   f"({', '.join(RATES)}; default {THESIS_RATE})")
    p.add_argument("--frames", default=None, help="emit exactly this many frames (the take's video)")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from capture.rates import parse_rate, rate_label
    from learning.features import audio as A
    from learning.features.extract import extract
    from learning.features.io import load_audio

    fps = parse_rate(args.fps)
    from pathlib import Path

    from geometry.errors import InputError

    if Path(args.out).suffix.lower() not in ("", ".npy"):
        raise InputError(f"--out {args.out}: the features are a .npy file", hint="name it FILE.npy")
    args.out = str(check_output(args.out, [args.audio], force=args.force, suffix=".npy"))  # numpy adds .npy
    from capture.media import wav_truncation_warning

    a = load_audio(args.audio)
    if truncated := wav_truncation_warning(args.audio):
        print(f"headpose: warning: {args.audio}: {truncated}", file=sys.stderr)
    for m in a.messages:
        print(f"headpose: note: {m}", file=sys.stderr)
    cfg = A.at_rate(A.preset(args.preset), fps)
    n_frames = _frame_count(args.frames, A.video_frame_count(len(a.samples), cfg), fps)
    t0 = time.perf_counter()
    feat = extract(args.kind, a.samples, cfg, n_frames)
    elapsed = max(time.perf_counter() - t0, 1e-9)
    with atomic_output(args.out) as tmp:
        np.save(tmp, np.asarray(feat, np.float32))
    out = {"out": args.out, "kind": args.kind, "preset": args.preset, "frames": int(feat.shape[0]),
           "dims": int(feat.shape[1]), "fps": rate_label(fps),
           "fps_exact": f"{fps.numerator}/{fps.denominator}", "window_samples": cfg.window_samples,
           "duration_s": a.duration_s,
           "realtime_factor": a.duration_s / elapsed, "notes": a.messages}
    if args.json:
        emit_json(out)
    else:
        print(f"{out['frames']} frames x {out['dims']} {args.kind} -> {args.out} "
              f"({out['realtime_factor']:.0f}x real time)")
    return 0


def _frame_count(text: str | None, audio_frames: int, fps: Fraction) -> int | None:
    """--frames as a count between 1 and the audio's frames plus one minute (a take's video), else InputError."""
    from geometry.errors import InputError

    if text is None:
        return None
    limit = audio_frames + int(60 * fps)
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value.is_integer() and 1 <= value <= limit):
        raise InputError(f"--frames {text} is not a frame count between 1 and {limit}",
                         hint=f"the audio spans {audio_frames} frames; give the take's video frame count")
    return int(value)
