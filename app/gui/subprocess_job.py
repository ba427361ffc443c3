"""Run a stage command (app.gui.commands.RunStageCommand) in a child process: a crash there (torch, a
trainer running out of memory) cannot take the window down, and the stage saves the same record
(stages/<name>.json) as the CLI and the in-process runner, because the child calls the stage's own
run(ctx, project, settings) with the settings the command resolved in the GUI.

    python -m app.gui.subprocess_job PROJECT STAGE SETTINGS_JSON
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any


def command_line(command: Any, project: Any) -> list[str]:
    """The child's arguments (after the interpreter) for a RunStageCommand on a project."""
    settings = command.resolve(project)
    return ["-m", "app.gui.subprocess_job", str(project.root), command.stage, json.dumps(settings.to_dict())]


def start(parent: Any, command: Any, project: Any) -> Any:
    """Start the child as a QProcess owned by `parent`; the caller connects `finished`."""
    from PySide6.QtCore import QProcess

    proc = QProcess(parent)
    proc.setProcessChannelMode(QProcess.ProcessChannelMode.SeparateChannels)
    proc.start(sys.executable, command_line(command, project))
    return proc


def settings_from_dict(cls: type, values: dict[str, Any]) -> Any:
    """A stage's Settings from its to_dict() (keys that are no field go back into `extra`)."""
    names = {f.name for f in dataclasses.fields(cls)} - {"extra"}
    return cls(**{k: v for k, v in values.items() if k in names},
               extra={k: v for k, v in values.items() if k not in names})


def main(argv: list[str]) -> int:
    """Open the project (no journal replay: the window owns the store) and run the stage; prints its Result
    as one JSON line; a bad input is one line on stderr and exit 1."""
    from app.jobs.base import JobContext
    from app.jobs.stage import stage
    from capture.project import Project
    from geometry.errors import InputError

    root, name, values = argv
    try:
        project = Project.open(root, replay=False)
        mod = stage(name).module
        result = mod.run(JobContext(), project, settings_from_dict(mod.Settings, json.loads(values)))
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(result.to_json()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
