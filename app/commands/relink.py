"""`headpose relink PROJECT`: find moved media (by name and fingerprint) or point a stream at a new file."""

from __future__ import annotations

import argparse

from app.commands._common import emit_json, open_project
from geometry.errors import InputError

COMMAND = "relink"
WRITES = True
HELP = "list missing/changed media of a project and relink moved files"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("new_path", nargs="?", help="the file's new location (with --take and --stream)")
    p.add_argument("--take", help="take of the stream to relink")
    p.add_argument("--stream", help="camera or subject name of the stream")
    p.add_argument("--search", metavar="FOLDER", help="look for every missing file under FOLDER")
    p.add_argument("--force", action="store_true", help="accept a file whose content changed")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    from capture.ingest import check_media, relink, search_and_relink

    project = open_project(args.project)
    fixed = []
    if args.search:
        fixed = search_and_relink(project, args.search)
    elif args.new_path:
        if not (args.take and args.stream):
            raise InputError("relinking one file needs --take and --stream")
        relink(project, args.take, args.stream, args.new_path, force=args.force)
        fixed = [{"take": args.take, "stream": args.stream, "new_path": args.new_path}]
    remaining = check_media(project)
    if args.json:
        emit_json({"relinked": fixed, "problems": remaining})
    else:
        for f in fixed:
            print(f"relinked {f['take']}/{f.get('stream') or f.get('camera') or f.get('audio')} -> {f['new_path']}")
        for prob in remaining:
            print(f"{prob['problem']}: {prob['path']}\n  {prob['hint']}")
        if not remaining:
            print("all media found")
    return 1 if remaining else 0
