"""A stage run in a child process (`python -m app.commands._stage_worker PROJECT STAGE SETTINGS_JSON`): the GUI's
isolated runs (app/gui/commands.py run_in_subprocess) start it so a crash in the stage (torch, a codec) cannot
take the window down. It runs the registry's one path (app/jobs/stage.py execute), so the record it writes is
the CLI's. Progress goes to stdout as JSON lines {"fraction", "message"}; a failure as one {"error"} line and
exit status 1. The parent holds the project lock while the child runs."""

from __future__ import annotations

import dataclasses
import json
import sys

from app.jobs.base import JobContext


def settings_from_json(name: str, text: str):
    """A stage's Settings from the JSON of its fields (dataclasses.asdict)."""
    from app.jobs.stage import stage

    cls = stage(name).module.Settings
    data = json.loads(text)
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in data.items() if k in names})


def _say(**fields) -> None:
    """One JSON line to the parent."""
    sys.stdout.write(json.dumps(fields) + "\n")
    sys.stdout.flush()


def main(argv: list[str]) -> int:
    """Run one stage on a project; the exit status says whether it succeeded."""
    from app.demo.truth import stage_inputs
    from app.jobs.stage import execute
    from capture.project import Project

    root, name, text = argv
    try:
        project = Project.open(root)
        ctx = JobContext(progress=lambda f, m: _say(fraction=float(f), message=str(m)))
        execute(name, ctx, project, settings_from_json(name, text), **stage_inputs(name, project))
    except Exception as e:  # noqa: BLE001 - every failure goes back to the parent as one line
        _say(error=(str(e).splitlines() or [type(e).__name__])[0] or type(e).__name__)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
