"""The `headpose` console script. Never imports Qt (the `gui` command imports app.gui lazily).

Sub-commands are discovered: every module in app/commands/ that defines `COMMAND`, `HELP`,
`add_arguments(parser)` and `run(args) -> int` becomes `headpose COMMAND`. A module may add nested
sub-commands itself (e.g. `headpose aam build`).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import app.commands
from geometry.errors import InputError


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every discovered sub-command."""
    parser = argparse.ArgumentParser(prog="headpose", description="Head-pose workstation: capture to models.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(app.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"app.commands.{info.name}")
        if not hasattr(mod, "COMMAND"):
            continue
        p = sub.add_parser(mod.COMMAND, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point: parse, dispatch, turn user errors into one line on stderr and a non-zero exit."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except InputError as e:
        print(f"headpose: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("headpose: interrupted", file=sys.stderr)
        return 130
    except OSError as e:
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"headpose: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
