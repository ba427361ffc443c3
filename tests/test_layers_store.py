"""Beside the layer rules: the CLI commands and the GUI never read the store's HDF5 layout themselves; they
read a stage's results through its contract load() (app/jobs/stage.py), so no module under app/commands or
app/gui imports h5py."""

from __future__ import annotations

from test_layers import REPO, _imports


def _h5py_importers(folder: str) -> list[str]:
    """Modules under `folder` (relative to the repository) that import h5py anywhere."""
    return [p.relative_to(REPO).as_posix() for p in sorted((REPO / folder).rglob("*.py")) if "h5py" in _imports(p)]


def test_commands_and_gui_never_import_h5py():
    bad = [p for folder in ("app/commands", "app/gui") for p in _h5py_importers(folder)]
    assert not bad, f"h5py imported by {bad}: read the stage's results through its load() instead"


def test_the_scan_sees_an_h5py_import(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("def f():\n    import h5py\n    return h5py\n")
    assert "h5py" in _imports(f)
