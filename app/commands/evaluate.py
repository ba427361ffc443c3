"""`headpose evaluate`: score predictions beside null baselines (a run on a corpus, or any sequence files)."""

from __future__ import annotations

import argparse
from fractions import Fraction
from pathlib import Path

from app.commands._common import add_force, check_output, emit_json, positive_int, run_stage
from capture.rates import RATES, THESIS_RATE

COMMAND = "evaluate"
HELP = "score predictions (RMSE, Pearson r, CCA three ways, motion statistics) beside null baselines"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", nargs="?", help="a training run folder (config.json + best checkpoint)")
    p.add_argument("--corpus", help="corpus HDF5 the run is evaluated on (with RUN_DIR)")
    p.add_argument("--split", default="test", help="corpus split to score (default: test, the held-out set)")
    p.add_argument("--samples", type=positive_int, default=None, help="samples per utterance for generative models")
    p.add_argument("--truth", nargs="+", help="ground-truth .npz file(s): rotation (frames×3 deg), "
                   "optional translation, shapes, audio; stacked with 'index' or one file per utterance")
    p.add_argument("--pred", nargs="+", help="prediction .npz file(s), same layout, paired by uid or order")
    p.add_argument("--fps", default=None, help=f"frame rate of the sequences ({', '.join(RATES)}; default: the "
                   f"files' own 'fps', else {THESIS_RATE})")
    p.add_argument("--seed", type=int, default=0, help="seed of the random nulls and permutations")
    p.add_argument("--tolerance", type=int, default=None, metavar="FRAMES",
                   help="frames a prediction may be shorter or longer than its truth (default: 5 or 2 %% of the "
                   "truth, whichever is larger); the longer side is trimmed and reported as trimmed_frames")
    p.add_argument("--align", choices=("start", "end", "centre"), default="start",
                   help="which frames line up when lengths differ: start (trim the end, default), end (trim the "
                   "start) or centre (trim both ends)")
    p.add_argument("--out", help="also write the full result as JSON here")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:

    from geometry.errors import InputError
    from learning.evaluate import compact

    if args.out:
        args.out = str(check_output(args.out, [*(args.truth or []), *(args.pred or []), args.corpus],
                                    force=args.force))
    if args.truth or args.pred:
        if not (args.truth and args.pred):
            raise InputError("--truth and --pred go together", hint="give both sets of .npz files")
        result = _from_files(args)
    elif args.run_dir:
        if not args.corpus:
            raise InputError("evaluating a run needs --corpus CORPUS.h5", path=args.run_dir)
        from app.jobs.evaluate import Settings

        st = Settings(runs=[args.run_dir], corpus=args.corpus, split=args.split, samples=args.samples,
                      seed=args.seed)
        result = next(iter(run_stage("evaluate", None, st).results.values()))  # standalone: no project
    else:
        raise InputError("nothing to evaluate", hint="give RUN_DIR --corpus CORPUS.h5, or --truth T.npz --pred P.npz")
    if args.out:
        from app.jobs.stage import to_json_text
        from capture.outputs import atomic_output

        with atomic_output(args.out) as tmp:
            Path(tmp).write_text(to_json_text(result), encoding="utf-8")
    if args.json:
        emit_json(compact(result))
    else:
        print_summary(result)
    return 0


def _from_files(args: argparse.Namespace) -> dict:
    """Pair truth and prediction utterances from .npz files and evaluate them."""
    import numpy as np

    from geometry.errors import InputError
    from learning import metrics as M
    from learning.evaluate import Pair, evaluate_pairs
    from learning.sequences import read_many

    truths, preds = _read(read_many, args.truth), _read(read_many, args.pred)
    fps = sequences_rate(args.fps, [*args.truth, *args.pred])
    tmap = {t["uid"]: t for t in truths}
    if set(tmap) == {p["uid"] for p in preds}:
        matched = [(tmap[p["uid"]], p) for p in preds]
    elif len(truths) == len(preds):
        matched = list(zip(truths, preds, strict=True))
    else:
        raise InputError(f"{len(truths)} truth and {len(preds)} predicted utterances with different ids",
                         path=args.pred[0], hint="give the same utterances (same 'uids'/'index') on both sides")
    pairs = []
    for t, p in matched:
        check_pair(t, p, args.tolerance)
        extras = {}
        ts, ps = t.get("shapes"), p.get("shapes")
        if ts is not None and ps is not None:
            n = min(len(ts), len(ps))
            extras["metrics"] = {"landmark_error_mm": M.landmark_error_mm(ts[:n], ps[:n]),
                                 "lip_vertex_error_mm": M.lip_vertex_error_mm(ts[:n], ps[:n])}
        audio = t["audio"] if t["audio"] is not None else p["audio"]
        pairs.append(Pair(uid=t["uid"], truth=t["pose"], pred=p["pose"], samples=p["samples"],
                          audio=None if audio is None else np.asarray(audio, float), extras=extras))
    rate = matched[0][0]["audio_rate_hz"]
    return evaluate_pairs(pairs, fps=float(fps), audio_rate_hz=rate, seed=args.seed, model="prediction",
                          tolerance=args.tolerance, align=args.align)


def sequences_rate(flag: str | None, paths: list[str]) -> Fraction:
    """The frame rate to score at: --fps, else the rate the files state ('fps'), else the thesis rate;
    a flag or a file that disagrees with another file is refused in one line."""
    from capture.rates import THESIS_FPS, parse_rate, rate_label
    from geometry.errors import InputError
    from learning.sequences import stated_rates

    try:
        given = {parse_rate(flag)} if flag is not None else set()
    except InputError as e:
        raise InputError(f"--fps: {e}") from None
    stated = stated_rates(paths)
    rates = set(stated.values()) | given
    if len(rates) > 1:
        said = ", ".join(f"{p}: {rate_label(r)}" for p, r in stated.items())
        raise InputError(f"the sequences disagree on the frame rate ({said}{', --fps ' + flag if flag else ''})",
                         path=next(iter(stated)), hint="predict truth and prediction at one rate")
    return rates.pop() if rates else THESIS_FPS


def check_pair(truth: dict, pred: dict, tolerance: int | None = None) -> None:
    """Refuse a prediction with NaN, fewer than 2 frames, or a length off the truth's by more than the
    tolerance (learning.evaluate.length_tolerance: 5 frames or 2 %, whichever is larger, unless given)."""
    from geometry.errors import InputError
    from learning.evaluate import length_tolerance

    uid, n_t, n_p = pred["uid"], len(truth["pose"]), len(pred["pose"])
    if pred.get("nan_frames"):
        raise InputError(f"prediction '{uid}' has {pred['nan_frames']} frame(s) with NaN or inf", path=pred["path"],
                         hint="every predicted frame must be a number; re-run the prediction")
    for what, d, n in (("prediction", pred, n_p), ("truth", truth, n_t)):
        if n < 2:
            raise InputError(f"{what} '{d['uid']}' has {n} frame(s); at least 2 are needed to score motion",
                             path=d["path"], hint="give whole utterances")
    allowed = length_tolerance(n_t, tolerance)
    if abs(n_t - n_p) > allowed:
        raise InputError(f"prediction '{uid}' has {n_p} frames but its truth ({truth['path']}) has {n_t}, more "
                         f"than the tolerance of {allowed} frames apart", path=pred["path"],
                         hint="predict the same span at the truth's frame rate (--fps), or raise --tolerance")


def _read(read_many, paths: list[str]) -> list[dict]:
    """Sequences from .npz files; an empty or damaged file is one line naming it."""
    import zipfile

    from geometry.errors import InputError

    for p in paths:
        try:
            with open(p, "rb") as fh:
                head = fh.read(4)
        except OSError as e:
            raise InputError(f"cannot read ({e.strerror})", path=p) from None
        if head != b"PK\x03\x04":
            raise InputError("not an .npz file (empty or damaged)", path=p, hint="save it with numpy.savez")
    try:
        return read_many(paths)
    except (EOFError, zipfile.BadZipFile) as e:
        raise InputError(f"cannot read the .npz files ({e})", path=paths[0]) from None


def print_summary(result: dict) -> None:
    """A short table of the model vs every null."""
    s = result["summary"]
    print(f"{result['n_utterances']} utterances, {result['n_frames']} frames")
    if result.get("small_sample"):
        print(f"WARNING: {result['small_sample']['message']}")
    for note in result["notes"]:
        if not note.startswith("small sample"):
            print(f"note: {note}")
    trimmed = {u["uid"]: u["trimmed_frames"] for u in result["utterances"] if u.get("trimmed_frames")}
    if trimmed:
        print("trimmed frames: " + ", ".join(f"{k} {v}" for k, v in trimmed.items()))
    cols = ("cca_pooled", "cca_per_utterance", "cca_leave_one_out", "rmse_deg", "rmse_deg_centred")
    print(f"{'':18}" + "".join(f"{c:>19}" for c in cols))
    print(f"{result['model']:18}" + "".join(f"{s.get(c, float('nan')):19.3f}" for c in cols))
    for name, v in s["nulls"].items():
        print(f"{name:18}" + "".join(f"{v.get(c, float('nan')):19.3f}" for c in cols))
    for k, m in s["margins"].items():
        print(f"margin {k}: {m['margin']:+.3f} over {m['best_null']}")
    if "verdict" in s:
        print(f"verdict: {s['verdict']['line']}")
    sr = s["smooth_random_cca_per_utterance"]
    print(f"chance: smooth random motion scores per-utterance CCA {sr['mean']:.2f} on average "
          f"(95th percentile {sr['p95']:.2f})")
