"""`headpose report RUN_DIR [RUN_DIR ...] --out report.html`: evaluation report with plots and tables."""

from __future__ import annotations

import argparse

from app.commands._common import add_force, check_output, emit, positive_int, run_stage

COMMAND = "report"
HELP = "write an HTML evaluation report (model vs nulls, published numbers, trajectory plots) for runs"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dirs", nargs="+", help="training run folder(s) (config.json + best checkpoint)")
    p.add_argument("--out", required=True, help="report .html to write (PNG plots go in <name>_files/)")
    p.add_argument("--corpus", help="corpus HDF5 (default: the one each run was trained on)")
    p.add_argument("--split", default="test", help="corpus split to report (default: test)")
    p.add_argument("--samples", type=positive_int, default=None, help="samples per utterance for generative models")
    p.add_argument("--seed", type=int, default=0, help="seed of the random nulls and permutations")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print one JSON object (report path, headline scores)")


def run(args: argparse.Namespace) -> int:
    from app.jobs.report import Settings

    check_output(args.out, [*args.run_dirs, args.corpus], force=args.force, parents=True)  # it makes the folder
    st = Settings(runs=list(args.run_dirs), corpus=args.corpus, out=args.out, split=args.split,
                  samples=args.samples, seed=args.seed)
    res = run_stage("report", None, st)  # standalone: run folders in, one .html out, no project
    return emit(args, res, lambda r: print(f"report written to {r.report}"))
