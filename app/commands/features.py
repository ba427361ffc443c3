"""`headpose features AUDIO --kind logfbank|mfcc|energy|f0|learned:DIR --fps RATE --out FILE.npy`: features at the
motion rate; `headpose features learn CORPUS.h5 --network dft|wave --out DIR`: train a front end (thesis §4.2)."""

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
    p.add_argument("audio", help="WAV/FLAC/MP3 or a video with sound (any rate; resampled to 16 kHz, down-mixed); "
                   "or the word 'learn' followed by a corpus to train a front end")
    p.add_argument("corpus", nargs="?", help="(features learn) corpus.h5 with audio and pose")
    p.add_argument("--kind", type=_kind, default="logfbank",
                   help=f"{', '.join(KINDS)}, or learned:FRONTEND_DIR (a front end from `features learn`)")
    p.add_argument("--network", choices=("dft", "wave"), help="(learn) Network 1 |DFT| or Network 2 raw waveform")
    p.add_argument("--epochs", type=int, default=None, help="(learn) maximum epochs (default 30)")
    p.add_argument("--patience", type=int, default=None, help="(learn) early-stopping patience (default 5)")
    p.add_argument("--seed", type=int, default=None, help="(learn) random seed (default 0)")
    p.add_argument("--hidden", default=None, help="(learn) Network 1's BLSTM units per layer (default 128,128,128)")
    p.add_argument("--stride", type=int, default=None, help="(learn) frames between training windows (default 10)")
    p.add_argument("--threads", type=int, default=None, help="(learn) torch CPU threads")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None, help="(learn) default: CUDA if present")
    p.add_argument("--preset", choices=("thesis", "greenwood2018"), default="thesis")
    p.add_argument("--out", required=True, help="output .npy (frames x dims, float32)")
    p.add_argument("--fps", default=THESIS_RATE, help="video frame rate: window 2 frames, hop 1 frame "
                   f"({', '.join(RATES)}; default {THESIS_RATE})")
    p.add_argument("--frames", default=None, help="emit exactly this many frames (the take's video)")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _kind(text: str) -> str:
    """A feature kind: one computed from audio, or learned:DIR."""
    if text in KINDS or text.startswith("learned:"):
        return text
    raise argparse.ArgumentTypeError(f"invalid choice: '{text}' (choose from {', '.join(KINDS)}, learned:DIR)")


def _existing(path: str) -> None:
    """An existing file, else one clear line (InputError) naming it."""
    from geometry.errors import InputError

    try:
        existing_file(path)
    except argparse.ArgumentTypeError as e:
        raise InputError(str(e), path=path, hint="check the path") from None


def _learn(args: argparse.Namespace) -> int:
    """`features learn CORPUS.h5 --network dft|wave --out DIR`."""
    from geometry.errors import InputError
    from learning.features.frontend import learn

    if not args.corpus or not args.network:
        raise InputError("features learn needs a corpus and --network", hint="headpose features learn CORPUS.h5 "
                         "--network dft --out FRONTEND/")
    _existing(args.corpus)
    hidden = [int(t) for t in args.hidden.split(",")] if args.hidden else None
    progress = None if args.json else (lambda m: print(m, file=sys.stderr, flush=True))
    s = learn(args.corpus, args.network, args.out, epochs=args.epochs, patience=args.patience, seed=args.seed,
              hidden=hidden, stride=args.stride, threads=args.threads, device=args.device, progress=progress)
    if args.json:
        emit_json({k: v for k, v in s.items() if k != "history"})
    else:
        print(f"{s['network']}: best val loss {s['best_val_loss']:.4f} at epoch {s['best_epoch']} of {s['epochs_run']}"
              f" ({s['params']} parameters, {s['front_params']} in the front end, {s['device']}, "
              f"{s['wall_s']:.0f} s) -> {s['out']}")
    return 0


def run(args: argparse.Namespace) -> int:
    import time

    if args.audio == "learn":
        return _learn(args)
    _existing(args.audio)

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
    front = None
    if args.kind.startswith("learned:"):
        from learning.features.frontend import load

        front = load(args.kind.split(":", 1)[1])
        fps = front.fps
    from capture.media import wav_truncation_warning

    a = load_audio(args.audio)
    if truncated := wav_truncation_warning(args.audio):
        print(f"headpose: warning: {args.audio}: {truncated}", file=sys.stderr)
    for m in a.messages:
        print(f"headpose: note: {m}", file=sys.stderr)
    cfg = A.at_rate(A.preset(args.preset), fps)
    n_frames = _frame_count(args.frames, A.video_frame_count(len(a.samples), cfg), fps)
    t0 = time.perf_counter()
    if front is not None:
        feat = front.features(a.samples, n_frames or A.video_frame_count(len(a.samples), cfg))
    else:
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
