"""`headpose demo`: make the synthetic demo project and run every stage on it, scoring each."""

from __future__ import annotations

import argparse
import sys

from app.commands._common import emit, existing_file, run_job

COMMAND = "demo"
HELP = "generate the synthetic demo project and run the whole pipeline on it (scored against ground truth)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo-project", help="folder for the demo project (default: demo-project)")
    p.add_argument("--size", choices=("tiny", "demo", "full"), default="demo", help="how big a rig to render")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same project)")
    p.add_argument("--motion", type=existing_file,
                   help="render this motion source (.npz: shapes, rotation, translation, audio)")
    p.add_argument("--stages", help="comma-separated score keys to run (default: all)")
    p.add_argument("--json", action="store_true", help='print {"project": PATH, "scores": {...}} as JSON')


def run(args: argparse.Namespace) -> int:
    from app.demo.pipeline import run_demo

    stages = args.stages.split(",") if args.stages else None
    result = run_job(run_demo, args.out, size=args.size, seed=args.seed, motion=args.motion, stages=stages)
    return emit(args, result, _print)


def _print(result: dict) -> None:
    """The project folder and every stage's scores."""
    print(f"demo project: {result['project']}")
    for stage, scores in result["scores"].items():
        print(f"  {stage}:")
        for k, v in scores.items():
            print(f"    {k:<28} {v:.4g}" if isinstance(v, float) else f"    {k:<28} {v}")
    if "report" in result:
        print(f"report: {result['report']}", file=sys.stdout)
