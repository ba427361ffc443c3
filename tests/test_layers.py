"""The layering rules of SPEC §2: imports only run downward, and only app/gui imports Qt."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LAYERS = ["geometry", "capture", "tracking", "learning", "app"]
QT = {"PySide6", "pyqtgraph", "shiboken6"}


def _imports(path: Path) -> set[str]:
    """Top-level module names imported anywhere in a file (absolute imports only)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _modules() -> list[tuple[str, Path]]:
    return [(pkg, p) for pkg in LAYERS for p in sorted((REPO / pkg).rglob("*.py"))]


def test_packages_import_only_lower_layers():
    bad = []
    for pkg, path in _modules():
        allowed = set(LAYERS[: LAYERS.index(pkg) + 1])
        for name in _imports(path) & set(LAYERS):
            if name not in allowed:
                bad.append(f"{path.relative_to(REPO)} imports {name}")
    assert not bad, "imports running upward through the layers:\n" + "\n".join(bad)


def test_only_app_gui_imports_qt():
    bad = [str(p.relative_to(REPO)) for _, p in _modules()
           if _imports(p) & QT and not p.relative_to(REPO).as_posix().startswith("app/gui/")]
    assert not bad, f"Qt imported outside app/gui: {bad}"


def test_scan_sees_a_violation(tmp_path):
    """The scanner itself works: a file importing PySide6 is reported."""
    f = tmp_path / "x.py"
    f.write_text("from PySide6.QtWidgets import QWidget\nimport capture.project\n")
    assert {"PySide6", "capture"} <= _imports(f)


BLOCK_QT = """
import importlib, pkgutil, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('PySide6', 'pyqtgraph', 'shiboken6'):
            raise ImportError('Qt is blocked in this test: ' + name)
sys.meta_path.insert(0, Block())
import geometry, capture, tracking, learning, app.cli
failed = []
for pkg in ('geometry', 'capture', 'tracking', 'learning', 'app'):
    mod = importlib.import_module(pkg)
    for info in pkgutil.walk_packages(mod.__path__, pkg + '.'):
        if info.name.startswith('app.gui'):
            continue
        try:
            importlib.import_module(info.name)
        except ImportError as e:
            failed.append(f'{info.name}: {e}')
assert not any(m.startswith(('PySide6', 'pyqtgraph')) for m in sys.modules), 'Qt got imported'
print('\\n'.join(failed))
sys.exit(1 if failed else 0)
"""


def test_every_non_gui_module_imports_without_qt():
    r = subprocess.run([sys.executable, "-c", BLOCK_QT], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_cli_help_runs_without_qt():
    code = BLOCK_QT.split("import geometry")[0] + (
        "import app.cli\ntry:\n    app.cli.main(['--help'])\nexcept SystemExit as e:\n    sys.exit(e.code)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "demo" in r.stdout and "info" in r.stdout


TRUTH = ("capture.synthetic", "capture.groundtruth", "app.demo")  # the synthetic world, its truth, the demo room


def _dotted_imports(path: Path) -> set[str]:
    """Every dotted module a file imports (`from a import b` counts as a.b too, absolute imports only)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def _truth_imports(path: Path) -> list[str]:
    """The ground-truth / synthetic / demo modules a file imports."""
    return sorted(n for n in _dotted_imports(path) if any(n == t or n.startswith(t + ".") for t in TRUTH))


def test_jobs_never_import_the_ground_truth_or_the_demo():
    bad = [f"{p.relative_to(REPO)} imports {', '.join(_truth_imports(p))}"
           for p in sorted((REPO / "app" / "jobs").rglob("*.py")) if _truth_imports(p)]
    assert not bad, "production jobs reaching the synthetic world or its truth (use app/demo):\n" + "\n".join(bad)


def test_truth_scan_sees_every_import_form(tmp_path):
    """The truth scanner catches `from capture import groundtruth`, dotted imports and the demo room."""
    f = tmp_path / "x.py"
    f.write_text("def f():\n    from capture import groundtruth\n    import capture.synthetic.rig\n"
                 "    from app.demo.truth import demo_truth\n    from capture import store\n")
    assert _truth_imports(f) == ["app.demo.truth", "app.demo.truth.demo_truth", "capture.groundtruth",
                                 "capture.synthetic.rig"]
