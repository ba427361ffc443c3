"""`headpose predict RUN_DIR AUDIO_OR_CORPUS --out FILE.npz`: whole-utterance predictions in real units."""

from __future__ import annotations

import argparse
from pathlib import Path

from app.commands._common import emit_json

COMMAND = "predict"
HELP = "predict head pose / face PCA for a corpus split or an audio file with a trained run"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="run folder from `headpose train` (uses best.pt)")
    p.add_argument("source", help="corpus .h5 (predicts a split) or an audio file (.wav/.flac)")
    p.add_argument("--out", required=True, help="output .npz")
    p.add_argument("--samples", type=int, default=1, help="CVAE: trajectories per utterance (thesis: 100)")
    p.add_argument("--split", default="test", help="corpus split to predict (default test)")
    p.add_argument("--seed", type=int, default=0, help="seed of the CVAE samples")
    p.add_argument("--json", action="store_true", help="print a JSON summary")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from learning.predict import load_run, predict_audio_file, predict_corpus

    run_ = load_run(args.run_dir)
    src = Path(args.source)
    arrays: dict[str, np.ndarray] = {}
    if src.suffix.lower() in (".h5", ".hdf5"):
        res = predict_corpus(run_, src, args.split, samples=args.samples, seed=args.seed)
        for uid, r in res.items():
            arrays[f"pred:{uid}"] = r["pred"]
            arrays[f"truth:{uid}"] = r["truth"]
        uids = list(res)
    else:
        arrays["pred:audio"] = predict_audio_file(run_, src, samples=args.samples, seed=args.seed)
        uids = ["audio"]
    arrays["uids"] = np.array(uids)
    np.savez_compressed(args.out, **arrays)
    summary = {"out": str(args.out), "utterances": len(uids), "model": run_.config["model"],
               "samples": args.samples}
    if args.json:
        emit_json(summary)
    else:
        print(f"wrote {len(uids)} predictions to {args.out}")
    return 0
