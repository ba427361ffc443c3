"""`headpose utterances import|list`: utterance in/out points from TextGrids or CSV, and the table."""

from __future__ import annotations

import argparse

from app.commands._common import emit_json, existing_file, finite_float, open_project
from geometry.errors import InputError

COMMAND = "utterances"
HELP = "import utterance in/out points (Praat TextGrid or CSV) or list the utterance table"


def WRITES(args: argparse.Namespace) -> bool:  # noqa: N802 - the CLI's per-module flag
    """Only `utterances import` changes the project (it runs holding the project lock)."""
    return args.action == "import"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    imp = sub.add_parser("import", help="import a TextGrid (one tier per subject) or a CSV")
    imp.add_argument("project")
    imp.add_argument("file", type=existing_file, help=".TextGrid or .csv")
    imp.add_argument("--take", help="the take a TextGrid belongs to (CSV rows name their take)")
    imp.add_argument("--offset-s", type=finite_float, default=0.0, help="seconds to add to the annotation's times")
    imp.add_argument("--replace", action="store_true",
                     help="replace the rows already stored for the imported takes and subjects")
    imp.add_argument("--json", action="store_true")
    ls = sub.add_parser("list", help="print the utterance table")
    ls.add_argument("project")
    ls.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    from capture.utterance_import import from_csv, from_textgrid, import_rows
    from capture.utterances import read_table

    project = open_project(args.project, read_only=args.action == "list")
    if args.action == "list":  # read-only: pending edits are shown from a scratch copy, never written
        try:
            rows = read_table(project.with_pending_edits())
        finally:
            project.close()  # drops the scratch copy
        if args.json:
            emit_json({"utterances": rows})
        else:
            for r in rows:
                flag = " (excluded)" if r["excluded"] else ""
                print(f"{r['id']:<10} {r['subject']} {r['role']:<8} {r['start_s']:8.3f}-{r['end_s']:8.3f} s  "
                      f"{r['transcript']}{flag}")
        return 0
    if args.file.lower().endswith(".csv"):
        rows = from_csv(project, args.file, args.offset_s)
    else:
        if not args.take:
            raise InputError("a TextGrid import needs --take")
        rows = from_textgrid(project, args.file, args.take, args.offset_s)
    new = import_rows(project, rows, replace=args.replace)
    if args.json:
        emit_json({"imported": len(new), "utterances": new})
    else:
        print(f"imported {len(new)} utterances into {', '.join(sorted({r['take'] for r in new}))}")
    return 0
