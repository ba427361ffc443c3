"""`headpose predict RUN_DIR AUDIO_OR_CORPUS --out FILE.npz`: whole-utterance predictions in real units.

From audio (WAV/FLAC/MP3, or a video's sound track) the run's own front end and frame rate are used; the
npz holds `rotation` (frames × 3 deg), `translation` (frames × 3 mm), `pca` and CVAE `samples` as the
model predicts them, with `units`, `fps` and `frames` (docs/models.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from app.commands._common import emit_json

COMMAND = "predict"
HELP = "predict head pose / face PCA for a corpus split or an audio file with a trained run"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="run folder from `headpose train` (uses best.pt)")
    p.add_argument("source", help="corpus .h5 (predicts a split), or audio: WAV/FLAC/MP3 or a video with sound")
    p.add_argument("--out", required=True, help="output .npz (an existing file is kept unless --force)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--samples", type=int, default=1, help="CVAE: trajectories per utterance (thesis: 100)")
    p.add_argument("--split", default="test", help="corpus split to predict (default test)")
    p.add_argument("--seed", type=int, default=0, help="seed of the CVAE samples")
    p.add_argument("--json", action="store_true", help="print a JSON summary")


def run(args: argparse.Namespace) -> int:
    import sys

    import numpy as np

    from learning.predict import load_run, predict_audio_arrays, predict_corpus

    run_ = load_run(args.run_dir)
    src = Path(args.source)
    inputs = [src, Path(args.run_dir)] + ([Path(run_.config["corpus"])] if run_.config.get("corpus") else [])
    out = _checked_out(Path(args.out), inputs, args.force)
    from app.commands._common import check_output
    from capture.outputs import atomic_output

    out = check_output(out, [i for i in inputs if not i.is_dir()], force=args.force)
    if not 1 <= args.samples <= 1000:
        from geometry.errors import InputError

        raise InputError(f"--samples {args.samples} is outside 1..1000", hint="e.g. --samples 100 for a CVAE")
    summary = {"out": str(out), "model": run_.config["model"], "samples": args.samples}
    if src.suffix.lower() in (".h5", ".hdf5"):
        arrays: dict[str, np.ndarray] = {}
        res = predict_corpus(run_, src, args.split, samples=args.samples, seed=args.seed)
        for uid, r in res.items():
            arrays[f"pred:{uid}"] = r["pred"]
            arrays[f"truth:{uid}"] = r["truth"]
        arrays["uids"] = np.array(list(res))
        arrays["fps"] = np.array(corpus_rate(src))  # the corpus clock, for animate and evaluate
        summary["utterances"] = len(res)
    else:
        arrays, info = predict_audio_arrays(run_, src, samples=args.samples, seed=args.seed)
        for note in info.pop("notes"):
            print(f"headpose: note: {note}", file=sys.stderr)
        summary.update(utterances=1, **info)
    with atomic_output(out) as tmp:
        np.savez_compressed(tmp, **arrays)
    if args.json:
        emit_json(summary)
    else:
        print(f"wrote {summary['utterances']} prediction(s) to {out}")
    return 0


def corpus_rate(path: Path) -> str:
    """A corpus's frame rate as an exact fraction ('25/1', '60000/1001')."""
    from capture.rates import parse_rate
    from learning.corpus_reader import Corpus

    with Corpus(path) as c:
        rate = parse_rate(c.fps)
    return f"{rate.numerator}/{rate.denominator}"


def _checked_out(out: Path, inputs: list[Path], force: bool) -> Path:
    """--out as given: an .npz that is none of the inputs, and new unless --force."""
    from geometry.errors import InputError

    if out.suffix.lower() != ".npz":
        raise InputError("--out must end in .npz", path=out, hint="e.g. --out pred.npz")
    resolved = out.resolve()
    for p in inputs:
        if resolved == p.resolve() or (p.is_dir() and p.resolve() in resolved.parents):
            raise InputError("--out would overwrite an input (the audio, the corpus or the run folder)",
                             path=out, hint="write the predictions somewhere else")
    if out.exists() and not force:
        raise InputError("--out already exists", path=out, hint="pass --force to overwrite it, or pick a new name")
    return out
