"""`headpose new DIR [--fps RATE] [--subject NAME=CAM[,CAM...]]... [--pair CAM-CAM]... [--rig RIG.toml]`."""

from __future__ import annotations

import argparse

from app.commands._common import emit_json
from capture.rates import RATES, THESIS_RATE
from geometry.errors import InputError

COMMAND = "new"
HELP = "create a new, empty project folder (default: the thesis rig, 2 subjects x 3 portrait cameras)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="folder to create the project in")
    p.add_argument("--name", help="project name (default: the folder name)")
    p.add_argument("--fps", default=None, help=f"frame rate: {' '.join(RATES)} (default {THESIS_RATE})")
    p.add_argument("--subject", action="append", default=[], metavar="NAME=CAM[,CAM...]",
                   help="a subject and their cameras (repeat per subject); none: the thesis template")
    p.add_argument("--pair", action="append", default=None, metavar="CAM-CAM",
                   help="a stereo pair of one subject's cameras (default: neighbouring cameras)")
    p.add_argument("--rig", help="a rig TOML file (fps, [[subjects]] name/cameras, pairs) instead of flags")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def parse_subjects(items: list[str]) -> dict[str, list[str]]:
    """['S1=cam_a,cam_b', ...] -> {'S1': ['cam_a', 'cam_b']}; malformed or repeated subjects are refused."""
    out: dict[str, list[str]] = {}
    for item in items:
        name, sep, cams = item.partition("=")
        cameras = [c.strip() for c in cams.split(",") if c.strip()]
        if not sep or not name.strip() or not cameras:
            raise InputError(f"--subject expects NAME=CAM[,CAM...], got {item!r}")
        if name.strip() in out:
            raise InputError(f"subject {name.strip()!r} is given twice", hint="list all its cameras in one --subject")
        out[name.strip()] = cameras
    return out


def parse_pairs(items: list[str]) -> list[tuple[str, str]]:
    """['a-b', ...] -> [('a', 'b')]; camera names may not contain '-' here."""
    out = []
    for item in items:
        a, sep, b = item.partition("-")
        if not sep or not a or not b or "-" in b:
            raise InputError(f"--pair expects CAM-CAM, got {item!r}")
        out.append((a, b))
    return out


def make_rig(args: argparse.Namespace):
    """The rig the flags (or the rig file) describe; no --subject and no --rig: the thesis template."""
    from capture.rates import drop_frame_default
    from capture.rig import custom_rig, dyadic_rig, load_rig_file

    if args.rig:
        if args.subject or args.pair:
            raise InputError("give either --rig or --subject/--pair, not both")
        rig = load_rig_file(args.rig)
        if args.fps:
            rig = custom_rig({s.name: s.cameras for s in rig.subjects}, rig.pairs, fps=args.fps)
        return rig
    if not args.subject:
        if args.pair:
            raise InputError("--pair needs --subject (the thesis template has its own pairs)")
        rig = dyadic_rig()
        rig.fps = args.fps or rig.fps
        rig.validate()
        rig.drop_frame = drop_frame_default(rig.frame_rate)
        return rig
    pairs = parse_pairs(args.pair) if args.pair is not None else None
    return custom_rig(parse_subjects(args.subject), pairs, fps=args.fps or THESIS_RATE)


def run(args: argparse.Namespace) -> int:
    from capture.project import Project

    rig = make_rig(args)
    project = Project.create(args.dir, rig, name=args.name)
    if args.json:
        emit_json({"project": str(project.root.resolve()), "fps": rig.fps,
                   "subjects": {s.name: s.cameras for s in rig.subjects}, "pairs": [list(p) for p in rig.pairs]})
    else:
        print(f"created project {project.name!r} at {project.root} ({rig.fps} fps, "
              f"{len(rig.subjects)} subject(s), {len(rig.cameras)} camera(s))")
    return 0
