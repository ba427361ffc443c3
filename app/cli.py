"""The `headpose` console script. Never imports Qt (the `gui` command imports app.gui lazily).

Sub-commands are discovered: every module in app/commands/ that defines `COMMAND`, `HELP`,
`add_arguments(parser)` and `run(args) -> int` becomes `headpose COMMAND`. A module may add nested
sub-commands itself (e.g. `headpose aam build`).

A module that changes a project sets `WRITES = True` (or a function of the parsed arguments): the command
then runs holding the project's lock (capture/lock.py), so two writers never interleave. Anything that
is not a user error still ends in one line (exit 70), with the traceback only under HEADPOSE_TRACEBACK=1.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import pkgutil
import sys

import app.commands
from geometry.errors import InputError


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr (exit 2), naming the bad argument."""

    def error(self, message: str):  # noqa: D401 - argparse override
        """Print `prog: error: message (usage: prog --help)` and exit 2."""
        self.exit(2, f"{self.prog}: error: {message} (usage: {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every discovered sub-command."""
    parser = OneLineParser(prog="headpose", description="Head-pose workstation: capture to models.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(app.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"app.commands.{info.name}")
        if not hasattr(mod, "COMMAND"):
            continue
        p = sub.add_parser(mod.COMMAND, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _writes=getattr(mod, "WRITES", False))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point: parse, dispatch, turn user errors into one line on stderr and a non-zero exit."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        with _writer_lock(args):
            return int(args._run(args) or 0)
    except InputError as e:
        print(f"headpose: error: {_one_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("headpose: interrupted", file=sys.stderr)
        return 130
    except OSError as e:
        if _disk_full(e):
            return 1
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"headpose: error: {where}{_one_line(e.strerror or e)}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001 - a bug: still one line, never a traceback for the user
        if _disk_full(e):  # HDF5 reports a full disk as "... requested and ... written" (errno 28)
            return 1
        if os.environ.get("HEADPOSE_TRACEBACK"):
            raise
        first = str(e).splitlines()[0] if str(e) else ""
        print(f"headpose: internal error: {type(e).__name__}: {first} (please report it; "
              "HEADPOSE_TRACEBACK=1 shows the traceback)", file=sys.stderr)
        return 70


def _one_line(e: object) -> str:
    """A message on one line (a library's message may span several)."""
    return " ".join(str(e).split())


def _disk_full(e: BaseException) -> bool:
    """Print the one line of a full disk (the file, the space free) when `e` is one; whether it was."""
    from capture.outputs import disk_full, is_disk_full

    if not is_disk_full(e):
        return False
    import re

    named = re.search(r"filename = '([^']+)'", str(e))  # HDF5 names the file in its message
    path = getattr(e, "filename", None) or (named.group(1).removesuffix(".tmp") if named else "the output")
    print(f"headpose: error: {_one_line(disk_full(path))}", file=sys.stderr)
    return True


def _writer_lock(args: argparse.Namespace) -> contextlib.AbstractContextManager:
    """The project lock for a command that writes a project (WRITES), else a no-op."""
    writes = args._writes(args) if callable(args._writes) else bool(args._writes)
    project = getattr(args, "project", None)
    if project and os.path.basename(project) == "project.toml":
        project = os.path.dirname(project) or "."
    if not writes or not project or not os.path.isfile(os.path.join(project, "project.toml")):
        return contextlib.nullcontext()  # not a project: the command itself says so
    from capture.lock import project_lock

    command = " ".join(["headpose", args.command, *[a for a in (getattr(args, "action", None),) if a]])
    return project_lock(project, command)


if __name__ == "__main__":
    sys.exit(main())
