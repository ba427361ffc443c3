"""Beside the layer rules: the GUI only renders and dispatches. No module under app/gui touches storage or the
demo itself: it reads a stage's results through the stage module's load() and read models (app/jobs), and
starts stages through RunStageCommand. An `ast` scan of every module fails on any use of `.store` (a project's
store), `Journal`, `calibration_store`, `h5py`, `app.demo`, or a stage module's private (underscore) names;
each form is caught on a planted example first. No module under app/commands imports h5py either."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from test_layers import REPO, _imports

FORBIDDEN = ("Journal", "calibration_store", "h5py")  # names that mean storage, wherever they appear
# review.py still reads the store and the demo's truth: issue 28 rewrites it (Review's store.array removal);
# the test below fails as soon as the file is clean, so this entry cannot outlive the fix
PENDING: dict[str, str] = {}  # file -> issue, while a panel is being moved off storage


def _stage_modules(tree: ast.AST) -> set[str]:
    """Local names bound to an app.jobs module (`from app.jobs import corpus`, `import app.jobs.x as y`)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "app.jobs":
            names.update(a.asname or a.name for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.asname for a in node.names if a.name.startswith("app.jobs.") and a.asname)
    return names


def _bad_module(module: str) -> bool:
    """Whether importing `module` reaches storage or the demo."""
    parts = module.split(".")
    return parts[0] == "h5py" or "calibration_store" in parts or module == "app.demo" or \
        module.startswith("app.demo.")


def violations(source: str, where: str = "<source>") -> list[str]:
    """Every forbidden use in one module's source, as 'where:line: what'."""
    tree = ast.parse(source)
    stages = _stage_modules(tree)
    out = []
    for node in ast.walk(tree):
        line = f"{where}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Attribute):
            if node.attr == "store":
                out.append(f"{line}: reads a project's store (.store)")
            elif node.attr in FORBIDDEN:
                out.append(f"{line}: uses .{node.attr}")
            elif isinstance(node.value, ast.Name) and node.value.id in stages and node.attr.startswith("_"):
                out.append(f"{line}: uses the stage's private {node.value.id}.{node.attr}")
        elif isinstance(node, ast.Name) and node.id in FORBIDDEN:
            out.append(f"{line}: uses {node.id}")
        elif isinstance(node, ast.Import):
            out += [f"{line}: imports {a.name}" for a in node.names if _bad_module(a.name)]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [a.name for a in node.names]
            if _bad_module(node.module) or any(n in FORBIDDEN for n in names):
                out.append(f"{line}: imports from {node.module}")
            if node.module.startswith("app.jobs") and any(n.startswith("_") for n in names):
                out.append(f"{line}: imports a stage's private name from {node.module}")
    return out


def _gui_modules() -> dict[str, str]:
    """{path relative to the repository: source} of every module under app/gui."""
    return {p.relative_to(REPO).as_posix(): p.read_text(encoding="utf-8")
            for p in sorted((REPO / "app" / "gui").rglob("*.py"))}


@pytest.mark.parametrize("planted, what", [
    ("def f(project):\n    return project.store.array('x')\n", ".store"),
    ("def f(self):\n    with self.window_.project.store.read() as f:\n        return f\n", ".store"),
    ("from capture.journal import Journal\n", "imports from capture.journal"),
    ("def f(p):\n    return Journal(p)\n", "uses Journal"),
    ("import capture.calibration_store as cs\n", "imports capture.calibration_store"),
    ("from capture.calibration_store import load_cameras\n", "imports from capture.calibration_store"),
    ("from capture import calibration_store\n", "imports from capture"),
    ("import capture\ncapture.calibration_store.load_views(1, 2)\n", ".calibration_store"),
    ("def f():\n    import h5py\n    return h5py.File('x')\n", "imports h5py"),
    ("from h5py import File\n", "imports from h5py"),
    ("from app.demo.truth import demo_truth\n", "imports from app.demo.truth"),
    ("import app.demo\n", "imports app.demo"),
    ("from app.jobs.corpus import _private\n", "private name"),
    ("from app.jobs import track\ntrack._TakeClockFrames(1, 2, 3)\n", "private track._TakeClockFrames"),
    ("import app.jobs.reconstruct as r\nr._helper()\n", "private r._helper"),
])
def test_the_scan_catches_each_form_on_a_planted_example(planted, what):
    found = violations(planted, "planted.py")
    assert found and any(what in v for v in found), found


def test_the_scan_passes_reading_through_the_stages():
    clean = ("from app.jobs import corpus, reconstruct\nfrom app.gui.commands import RunStageCommand\n"
             "def f(project):\n    res = reconstruct.load(project)\n    return res.arrays(project, 'T', 'A'), "
             "corpus.default_out(project), RunStageCommand('track')\n")
    assert violations(clean) == []


def test_gui_modules_only_render_and_dispatch():
    found = {path: violations(src, path) for path, src in _gui_modules().items()}
    bad = [v for path, vs in found.items() if path not in PENDING for v in vs]
    assert not bad, "the GUI touches storage or the demo (read through the stage's load() instead):\n" + \
        "\n".join(bad)
    for path, issue in PENDING.items():  # an allowance ends the moment its file is clean
        assert found.get(path), f"{path} is clean now: remove it from PENDING ({issue})"


def test_commands_never_import_h5py():
    bad = [p.relative_to(REPO).as_posix() for p in sorted((REPO / "app" / "commands").rglob("*.py"))
           if "h5py" in _imports(p)]
    assert not bad, f"h5py imported by {bad}: read the stage's results through its load() instead"


def test_import_scan_sees_an_h5py_import(tmp_path: Path):
    f = tmp_path / "x.py"
    f.write_text("def f():\n    import h5py\n    return h5py\n")
    assert "h5py" in _imports(f)
