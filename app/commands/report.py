"""`headpose report RUN_DIR [RUN_DIR ...] --out report.html`: evaluation report with plots and tables."""

from __future__ import annotations

import argparse

from app.commands._common import add_force, check_output, cli_context, emit_json, positive_int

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
    from pathlib import Path

    from app.jobs.report import report_runs

    check_output(args.out, [*args.run_dirs, args.corpus], force=args.force)
    names: dict[str, str] = {}
    for rd in args.run_dirs:
        name = Path(rd).resolve().name
        while name in names:
            name += "'"
        names[name] = rd
    ctx, bar = cli_context(quiet=False)
    try:
        res = report_runs(ctx, names, args.corpus, args.out, split=args.split, samples=args.samples,
                          seed=args.seed)
    finally:
        if bar:
            bar.close()
    heads = {n: {k: r["summary"].get(k) for k in ("cca_pooled", "rmse_deg", "cca_per_utterance")}
             for n, r in res["results"].items()}
    if args.json:
        emit_json({"report": res["report"], "runs": heads})
    else:
        print(f"report written to {res['report']}")
    return 0
