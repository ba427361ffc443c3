"""`headpose aam build|fit`: build an AAM from any annotated image set, fit it to images (with NME scores)."""

from __future__ import annotations

import argparse
import glob

from app.commands._common import (
    add_force,
    bounded,
    check_output,
    emit_json,
    existing_file,
    nonneg_float,
    nonneg_int,
    positive_float,
)

COMMAND = "aam"
HELP = "build an active appearance model from annotated images, or fit one to images"


def WRITES(args: argparse.Namespace) -> bool:  # noqa: N802 - the CLI's convention (a flag or a function)
    """`aam build PROJECT --camera C` writes the project's model: it holds the project lock."""
    return args.aam_command == "build" and bool(getattr(args, "project", None))


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="aam_command", required=True)
    b = sub.add_parser("build", help="build a model from images and .pts/.ljson landmarks, or a project camera's "
                                     "annotations (aam build PROJECT --camera C)")
    b.add_argument("project", nargs="?", help="project folder: build the camera's AAM from its annotations")
    b.add_argument("--camera", help="with PROJECT: the camera whose annotations to build from")
    b.add_argument("--take", action="append", help="with PROJECT: only this take's annotations (repeat)")
    b.add_argument("--exclude-auto", action="store_true", help="with PROJECT: leave out unreviewed auto ones")
    b.add_argument("--images", help="glob of image files")
    b.add_argument("--landmarks", help="glob of .pts or .ljson files (matched by name)")
    b.add_argument("--out", help="model file to write (.h5)")
    b.add_argument("--levels", type=bounded(int, 1, 8), default=2, help="pyramid levels (default 2)")
    b.add_argument("--features", default="igo", choices=["grey", "igo"], help="image features (default igo)")
    b.add_argument("--ref-width", type=positive_float, default=70.0, help="mean-shape width at the finest level, px")
    b.add_argument("--no-start-correction", action="store_true",
                   help="with --images: do not learn the generic landmarks' offset from these labels (learnt by "
                        "default with the landmarks extra, for iBUG 68 labels; `aam fit --init detect` applies it)")
    add_force(b)
    b.add_argument("--json", action="store_true", help="print one JSON object")
    f = sub.add_parser("fit", help="fit a model to images; NME against their landmarks")
    f.add_argument("--model", required=True, type=existing_file, help="model file (.h5)")
    f.add_argument("--images", required=True, help="glob of image files")
    f.add_argument("--init", required=True, help="glob of landmark files to start from, or 'detect'")
    f.add_argument("--landmarks", "--truth", dest="landmarks",
                   help="glob of ground-truth landmark files to score against (default: the --init files)")
    f.add_argument("--detect-with", default="auto", choices=["auto", "landmarks", "box"],
                   help="--init detect: start from the generic 68-point landmarks (the landmarks extra), the "
                        "mean shape in the face box, or the landmarks where installed (auto, default)")
    f.add_argument("--perturb", type=nonneg_float, default=0.0, help="perturb the start by a similarity of SIGMA")
    f.add_argument("--seed", type=nonneg_int, default=0, help="random seed of --perturb")
    f.add_argument("--iters", type=nonneg_int, default=None,
                   help="project-out iterations per level after the learnt steps (default: 0 with a cascade, else 20)")
    f.add_argument("--json", action="store_true", help="print one JSON object")


MAX_COORD_PX = 100_000.0  # no camera frame is this large: a coordinate beyond it is a broken file


def check_landmarks(pattern: str | None) -> None:
    """Refuse landmark files (a glob) with non-finite or absurd coordinates before any model work."""
    import numpy as np

    from geometry.errors import InputError
    from tracking.markup import read_landmarks

    for path in sorted(glob.glob(pattern or "")):
        if path.lower().endswith((".pts", ".ljson")):
            xy = read_landmarks(path)
            if not np.isfinite(xy).all() or np.abs(xy).max(initial=0.0) > MAX_COORD_PX:
                raise InputError(f"landmark coordinates are not finite or beyond {MAX_COORD_PX:.0f} px", path=path,
                                 hint="fix the file: points are 0-based pixel positions in its image")


def run(args: argparse.Namespace) -> int:
    from app.jobs import aam as job

    if args.aam_command == "build":
        out = _build(args)
        if args.json:
            emit_json(out)
        else:
            print(f"built {out['model']} from {out['images']} images: {out['shape_modes']} shape modes, "
                  f"{out['appearance_modes']} appearance modes, {out['seconds']:.1f} s")
        return 0
    check_landmarks(args.landmarks or (None if args.init == "detect" else args.init))
    out = job.fit_files(args.model, args.images, args.init, args.landmarks, perturb=args.perturb,
                        seed=args.seed, iters=args.iters, detect_with=args.detect_with)
    if args.json:
        emit_json(out)
        return 0
    for r in out["images"]:
        if r["nme"] is None:
            print(f"{r['image']}: no face detected")
            continue
        print(f"{r['image']}: nme {r['nme_init']:.4f} -> {r['nme']:.4f}, {r['iterations']} iterations"
              f"{'' if r['converged'] else ' (not converged)'}")
    s = out["summary"]
    print(f"start: {s['init']}")
    print(f"mean nme {s['nme_init_mean']:.4f} -> {s['nme_mean']:.4f} (median {s['nme_median']:.4f}), "
          f"improved {100 * s['improved_fraction']:.0f} %, converged {100 * s['converged_fraction']:.0f} %, "
          f"{s['fits_per_s']:.0f} fits/s" + (f", no face detected in {s['missed']}" if s["missed"] else ""))
    return 0


def _build(args: argparse.Namespace) -> dict:
    """`aam build`: from a project camera's annotations, or from image and landmark globs."""
    from app.jobs import aam as job
    from geometry.errors import InputError

    opts = {"levels": args.levels, "features": args.features, "ref_width_px": args.ref_width}
    if args.project:
        from app.commands._common import cli_context, open_project
        from app.jobs.annotate import build_from_project

        if not args.camera:
            raise InputError("aam build PROJECT needs --camera", hint="name the camera whose model to build")
        from capture.outputs import inside

        project = open_project(args.project)
        inside(project.root, "models", "the models folder")  # a symlink leading out of the project is refused
        try:
            return build_from_project(cli_context(quiet=True)[0], project, args.camera, args.take,
                                      args.exclude_auto, **opts)
        finally:
            project.close()
    if not (args.images and args.landmarks and args.out):
        raise InputError("aam build needs PROJECT --camera C, or --images, --landmarks and --out")
    from capture.outputs import atomic_output

    out = check_output(args.out, [*glob.glob(args.images), *glob.glob(args.landmarks)], force=args.force)
    check_landmarks(args.landmarks)
    with atomic_output(out) as tmp:
        res = job.build_from_files(args.images, args.landmarks, str(tmp), learn_start=not args.no_start_correction,
                                   **opts)
    return {**res, "model": str(out)}
