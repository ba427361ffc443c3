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
    """The project folder, every stage's scores (each key once, booleans yes/no), then the verdict table."""
    from app.demo.verdict import shown

    print(f"demo project: {result['project']}")
    for stage, scores in result["scores"].items():
        print(f"  {stage}:")
        for k, v in scores.items():
            print(f"    {k:<34} {shown(v)}")
    if result.get("utterances"):
        print(f"({result['utterances']})")
    for name, v in (result.get("run_verdicts") or {}).items():
        if v:
            print(f"run {name}: {'PASS' if v['pass'] else 'FAIL'} — {v['line']}")
    rows = result.get("verdict") or []
    if rows:
        print(f"{'stage':<15} {'metric':<30} {'value':>10} {'unit':<6} {'target':<12} result")
        for r in rows:
            ok = {True: "pass", False: "FAIL", None: "not scored"}[r["pass"]]
            print(f"{r['stage']:<15} {r['metric']:<30} {shown(r['value']):>10} {r['unit']:<6} {r['target']:<12} {ok}")
    if result.get("seconds"):
        print("stage time: " + ", ".join(f"{k} {v:.0f} s" for k, v in result["seconds"].items()))
    if "report" in result:
        print(f"report: {result['report']}", file=sys.stdout)
