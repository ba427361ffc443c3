"""`headpose aam build|fit`: build an AAM from any annotated image set, fit it to images (with NME scores)."""

from __future__ import annotations

import argparse

from app.commands._common import emit_json

COMMAND = "aam"
HELP = "build an active appearance model from annotated images, or fit one to images"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="aam_command", required=True)
    b = sub.add_parser("build", help="build a model from images and .pts/.ljson landmarks")
    b.add_argument("--images", required=True, help="glob of image files")
    b.add_argument("--landmarks", required=True, help="glob of .pts or .ljson files (matched by name)")
    b.add_argument("--out", required=True, help="model file to write (.h5)")
    b.add_argument("--levels", type=int, default=2, help="pyramid levels (default 2)")
    b.add_argument("--features", default="igo", choices=["grey", "igo"], help="image features (default igo)")
    b.add_argument("--ref-width", type=float, default=70.0, help="mean-shape width at the finest level, px")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    f = sub.add_parser("fit", help="fit a model to images; NME against their landmarks")
    f.add_argument("--model", required=True, help="model file (.h5)")
    f.add_argument("--images", required=True, help="glob of image files")
    f.add_argument("--init", required=True, help="glob of landmark files to start from, or 'detect'")
    f.add_argument("--landmarks", "--truth", dest="landmarks",
                   help="glob of ground-truth landmark files to score against (default: the --init files)")
    f.add_argument("--perturb", type=float, default=0.0, help="perturb the start by a similarity of SIGMA")
    f.add_argument("--seed", type=int, default=0, help="random seed of --perturb")
    f.add_argument("--iters", type=int, default=None,
                   help="project-out iterations per level after the learnt steps (default: 0 with a cascade, else 20)")
    f.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from app.jobs import aam as job

    if args.aam_command == "build":
        out = job.build_from_files(args.images, args.landmarks, args.out, levels=args.levels,
                                   features=args.features, ref_width_px=args.ref_width)
        if args.json:
            emit_json(out)
        else:
            print(f"built {out['model']} from {out['images']} images: {out['shape_modes']} shape modes, "
                  f"{out['appearance_modes']} appearance modes, {out['seconds']:.1f} s")
        return 0
    out = job.fit_files(args.model, args.images, args.init, args.landmarks, perturb=args.perturb,
                        seed=args.seed, iters=args.iters)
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
    print(f"mean nme {s['nme_init_mean']:.4f} -> {s['nme_mean']:.4f} (median {s['nme_median']:.4f}), "
          f"improved {100 * s['improved_fraction']:.0f} %, converged {100 * s['converged_fraction']:.0f} %, "
          f"{s['fits_per_s']:.0f} fits/s" + (f", no face detected in {s['missed']}" if s["missed"] else ""))
    return 0
