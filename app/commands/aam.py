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
    positive_float,
    positive_int,
)

COMMAND = "aam"
HELP = "build an active appearance model from annotated images, or fit one to images"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="aam_command", required=True)
    b = sub.add_parser("build", help="build a model from images and .pts/.ljson landmarks")
    b.add_argument("--images", required=True, help="glob of image files")
    b.add_argument("--landmarks", required=True, help="glob of .pts or .ljson files (matched by name)")
    b.add_argument("--out", required=True, help="model file to write (.h5)")
    b.add_argument("--levels", type=bounded(int, 1, 8), default=2, help="pyramid levels (default 2)")
    b.add_argument("--features", default="igo", choices=["grey", "igo"], help="image features (default igo)")
    b.add_argument("--ref-width", type=positive_float, default=70.0, help="mean-shape width at the finest level, px")
    add_force(b)
    b.add_argument("--json", action="store_true", help="print one JSON object")
    f = sub.add_parser("fit", help="fit a model to images; NME against their landmarks")
    f.add_argument("--model", required=True, type=existing_file, help="model file (.h5)")
    f.add_argument("--images", required=True, help="glob of image files")
    f.add_argument("--init", required=True, help="glob of landmark files to start from, or 'detect'")
    f.add_argument("--landmarks", help="glob of ground-truth landmark files (default: the --init files)")
    f.add_argument("--perturb", type=nonneg_float, default=0.0, help="perturb the start by a similarity of SIGMA")
    f.add_argument("--seed", type=int, default=0, help="random seed of --perturb")
    f.add_argument("--iters", type=positive_int, default=30, help="iterations per level (default 30)")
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
        check_output(args.out, [*glob.glob(args.images), *glob.glob(args.landmarks)], force=args.force)
        check_landmarks(args.landmarks)
        out = job.build_from_files(args.images, args.landmarks, args.out, levels=args.levels,
                                   features=args.features, ref_width_px=args.ref_width)
        if args.json:
            emit_json(out)
        else:
            print(f"built {out['model']} from {out['images']} images: {out['shape_modes']} shape modes, "
                  f"{out['appearance_modes']} appearance modes, {out['seconds']:.1f} s")
        return 0
    check_landmarks(args.landmarks or (None if args.init == "detect" else args.init))
    out = job.fit_files(args.model, args.images, args.init, args.landmarks, perturb=args.perturb,
                        seed=args.seed, iters=args.iters)
    if args.json:
        emit_json(out)
        return 0
    for r in out["images"]:
        print(f"{r['image']}: nme {r['nme_init']:.4f} -> {r['nme']:.4f}, {r['iterations']} iterations"
              f"{'' if r['converged'] else ' (not converged)'}")
    s = out["summary"]
    print(f"mean nme {s['nme_init_mean']:.4f} -> {s['nme_mean']:.4f} (median {s['nme_median']:.4f}), "
          f"converged {100 * s['converged_fraction']:.0f} %, {s['fits_per_s']:.0f} fits/s")
    return 0
