"""`headpose landmarks detect --images GLOB --out DIR`: generic 68-point landmarks (dlib, optional extra)."""

from __future__ import annotations

import argparse
import sys

from app.commands._common import emit, run_job

COMMAND = "landmarks"
HELP = "generic face landmarks from a shipped 68-point model (optional extra: headpose-workstation[landmarks])"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="landmarks_command", required=True)
    d = sub.add_parser("detect", help="write one iBUG .pts per image with a face; list the images without one")
    d.add_argument("--images", required=True, help="glob of image files (quote it)")
    d.add_argument("--out", required=True, help="folder for the .pts files")
    d.add_argument("--score", metavar="GLOB", help="truth landmark files to score against (NME, outer eye corners)")
    d.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from app.jobs.annotate import detect_images
    from capture.outputs import final_name, refuse_managed

    refuse_managed(final_name(args.out))  # the .pts folder is never inside a project's managed tree

    return emit(args, run_job(detect_images, args.images, args.out, args.score, quiet=args.json),
                lambda out: _print(out, args.out))


def _print(out: dict, folder: str) -> None:
    """How many images had a face, which had none, and the score against the truth."""
    by = ", ".join(f"{n} by {name}" for name, n in out.get("found_by", {}).items())
    print(f"{len(out['written'])} of {out['images']} images have a face ({by}); .pts files in {folder}")
    for path in out["no_face"]:
        print(f"no face: {path}", file=sys.stderr)
    if "score" in out:
        s = out["score"]
        print(f"nme mean {s['nme_mean']:.4f} (median {s['nme_median']:.4f}) over {s['detected']} of "
              f"{s['faces']} faces")
