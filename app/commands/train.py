"""`headpose train CORPUS.h5 --model KIND --out RUN_DIR`: train (or resume) one model, progress on stderr."""

from __future__ import annotations

import argparse

from app.commands._common import bounded, emit, nonneg_float, nonneg_int, positive_int, run_stage
from learning.models import registry

COMMAND = "train"
HELP = "train a head-pose / face model on a corpus (resumes RUN_DIR if it holds a checkpoint)"


def _ints(text: str) -> list[int]:
    """'128,64,32' -> [128, 64, 32]."""
    return [int(t) for t in text.split(",") if t.strip()]


def _features(text: str) -> str:
    """A stored stream name or a computed one (learning/features/derived.py)."""
    from learning.features.derived import is_derived

    if text in ("logfbank", "phones", "pca") or is_derived(text):
        return text
    raise argparse.ArgumentTypeError(f"invalid choice: '{text}' (logfbank, phones, pca, learned:DIR, text, A+B)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("corpus", help="corpus HDF5 file (from `headpose corpus`)")
    p.add_argument("--model", required=True, choices=registry.names(), help="model kind (see docs/models.md)")
    p.add_argument("--out", required=True, help="run folder (config.json, metrics.jsonl, last.pt, best.pt)")
    p.add_argument("--subject", help="subject for per-subject models (default: the first; 'all' pools every subject)")
    p.add_argument("--features", type=_features, help="input stream: logfbank, phones, pca, or a computed one "
                   "(learned:FRONTEND_DIR, text, logfbank+text; docs/features.md)")
    p.add_argument("--epochs", type=positive_int, help="maximum epochs (default 100)")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--nproc", type=bounded(int, 1, 64), default=1,
                   help="DistributedDataParallel processes via torchrun")
    p.add_argument("--window", type=bounded(int, 29, 129), help="window length in frames, 29..129 (default 129)")
    p.add_argument("--pad", action="store_true", default=None, help="keep short utterances, padded + masked")
    p.add_argument("--batch-size", type=positive_int, help="windows per batch (default 64)")
    p.add_argument("--lr", type=bounded(float, 0.0, 10.0, lo_open=True), help="initial learning rate (default 1e-3)")
    p.add_argument("--patience", type=positive_int, help="epochs without validation gain before stopping (10)")
    p.add_argument("--schedule", choices=["early", "thesis"], help="early stop, or reload best and lr/10")
    p.add_argument("--dropout", type=bounded(float, 0.0, 0.95), help="dropout between layers (default 0.5)")
    p.add_argument("--hidden", type=_ints, help="units per direction per layer, e.g. 32,32,32")
    p.add_argument("--max-windows", type=positive_int, help="random windows per epoch (default: all)")
    p.add_argument("--val-stride", type=positive_int, help="use every k-th validation window (default 1)")
    p.add_argument("--checkpoint-every", type=positive_int, help="also checkpoint every k batches (default: epochs)")
    p.add_argument("--kl-weight", type=nonneg_float, help="CVAE KL weight (default 1)")
    p.add_argument("--kl-warmup-epochs", type=nonneg_int, help="CVAE KL linear warm-up epochs (CVAE default 10)")
    p.add_argument("--kl-free-bits", type=nonneg_float, help="CVAE free bits: nats per latent dim per window the KL "
                                                              "does not penalise (see docs/models.md)")
    p.add_argument("--pretrain-epochs", type=nonneg_int, help="joint model: epochs of PCA-route pre-training")
    p.add_argument("--threads", type=bounded(int, 1, 1024), help="torch CPU threads")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], help="default: CUDA when present")
    p.add_argument("--json", action="store_true", help="print the run summary as one JSON object")


OPTIONS = ["subject", "features", "epochs", "seed", "window", "pad", "batch_size", "lr", "patience",
           "schedule", "dropout", "hidden", "max_windows", "val_stride", "checkpoint_every", "kl_weight",
           "kl_warmup_epochs", "kl_free_bits", "pretrain_epochs", "threads", "device"]


def _check_run_args(args: argparse.Namespace) -> None:
    """Refuse what argparse cannot see: a file (the corpus, say) as run folder, CUDA without a GPU."""
    from pathlib import Path

    from capture.outputs import final_name, refuse_managed
    from geometry.errors import InputError

    out = Path(args.out)
    refuse_managed(final_name(out))  # never a run folder inside a project's store, media or journal
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {args.out} is a file, not a run folder (a run resumes in its folder)",
                         hint="give a folder name")
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise InputError("--device cuda: no CUDA GPU is available here", hint="use --device cpu or auto")


def run(args: argparse.Namespace) -> int:
    from app.jobs.train import Settings

    _check_run_args(args)
    opts = {k: getattr(args, k) for k in OPTIONS if k != "subject" and getattr(args, k) is not None}
    st = Settings(model=args.model, subject=args.subject, out=args.out, corpus=args.corpus, nproc=args.nproc,
                  extra=opts)
    from pathlib import Path

    out, fresh = Path(args.out), not Path(args.out).exists()
    try:
        res = run_stage("train", None, st)  # standalone: a corpus file in, a run folder out, no project
    except BaseException:
        _drop_unstarted(out, fresh)
        raise
    return emit(args, res.summary, _print)


def _drop_unstarted(out, fresh: bool) -> None:
    """Remove the run folder a refused run made (it holds no checkpoint): a refusal leaves nothing behind."""
    import shutil

    if fresh and out.is_dir() and not any(out.rglob("*.pt")):
        shutil.rmtree(out, ignore_errors=True)


def _print(summary: dict) -> None:
    """The run's best epoch and why it stopped."""
    print(f"{summary['model']}: best validation loss {summary['best_val_loss']:.5f} at epoch "
          f"{summary['best_epoch']} ({summary['stop_reason']}); run in {summary['run_dir']}")
