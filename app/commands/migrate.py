"""`headpose migrate PROJECT`: bring an older store up to the current schema, and finish an interrupted commit."""

from __future__ import annotations

import argparse

from app.commands._common import emit_json

COMMAND = "migrate"
HELP = "migrate a project's store to the current schema (the old file is kept as store.v1.h5)"
WRITES = True


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from capture.project import Project
    from capture.store import SCHEMA_VERSION, file_schema
    from capture.store_migrate import V1_FILE_SUFFIX

    root = Path(args.project)
    if root.name == "project.toml":
        root = root.parent
    store_path = root / "store.h5"
    if not (root / "project.toml").is_file():
        from geometry.errors import InputError

        raise InputError("not a project folder (no project.toml)", path=root)
    before = file_schema(store_path)
    project = Project.open(root, migrate=True)  # verifies bit for bit before it commits; keeps the old file
    after = file_schema(project.store.path)
    kept = store_path.with_suffix(V1_FILE_SUFFIX)
    out = {"project": str(root), "schema_before": before, "schema_after": after,
           "backup": str(kept) if before < SCHEMA_VERSION and kept.exists() else None}
    project.close()
    if args.json:
        emit_json(out)
    elif before < after:
        print(f"migrated {store_path} from schema {before} to {after}; the old file is kept as {kept.name}")
    else:
        print(f"{store_path} is already at schema {after}; nothing to migrate")
    return 0
