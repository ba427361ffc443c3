"""Every `from X import Y` in bench/ resolves on the current tree: the benchmarks import most names lazily,
inside functions, so a renamed or moved function breaks a benchmark only when it is run (as
`choose_training_frames` once broke `bench/scale.py --cluster`)."""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((REPO / "bench").glob("*.py"))


def _imports(path: Path) -> list[tuple[str, str]]:
    """(module, name) of every absolute `from module import name` in the file, at any depth."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [(node.module, a.name) for a in node.names if a.name != "*"]
    return out


def _resolves(module: str, name: str) -> bool:
    """Whether `from module import name` would work (an attribute or a submodule)."""
    mod = importlib.import_module(module)
    if hasattr(mod, name):
        return True
    try:
        importlib.import_module(f"{module}.{name}")
    except ImportError:
        return False
    return True


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.name for p in SCRIPTS])
def test_every_name_a_benchmark_imports_exists(script, monkeypatch):
    monkeypatch.syspath_prepend(str(REPO / "tests"))
    optional = {"python_speech_features"}  # a peer implementation, installed with the test extra only
    local = {p.stem for p in SCRIPTS} - {"capture"}  # bench modules importing each other (bench/ first on sys.path)
    missing = []
    for module, name in _imports(script):
        if module in local:
            assert (REPO / "bench" / f"{module}.py").is_file()
            continue
        if module.split(".")[0] in optional and module.split(".")[0] not in sys.modules:
            try:
                importlib.import_module(module)
            except ImportError:
                continue
        if not _resolves(module, name):
            missing.append(f"from {module} import {name}")
    assert not missing, f"{script.name}: {missing}"
