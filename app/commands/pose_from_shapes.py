"""`headpose pose-from-shapes SHAPES.npz`: head pose / deformation separation alone, on any T x M x 3 sequence."""

from __future__ import annotations

import argparse

from app.commands._common import add_force, check_output, emit_json, existing_file, positive_int

COMMAND = "pose-from-shapes"
HELP = "separate rigid head pose from deformation in a T x M x 3 shape sequence (.npz key 'shapes', mm)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("shapes", type=existing_file,
                   help=".npz file with key 'shapes' (T x M x 3, mm; NaN for missing points)")
    p.add_argument("--reference", default="auto",
                   help="neutral span START:END, or auto (still, at rest and near the mean head orientation)")
    p.add_argument("--reference-frames", type=positive_int, default=10, help="length of the auto span (frames)")
    p.add_argument("--stable", default="auto",
                   help="comma-separated point indices, or auto (still points spread over the head)")
    p.add_argument("--out", required=True, help="output .npz: rotation, translation, deformation, reference, stable")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print a summary as one JSON object")


def load_shapes(path: str):
    """The 'shapes' array of an .npz (InputError naming the file otherwise)."""
    import numpy as np

    from geometry.errors import InputError
    from geometry.npz import first_key, read_npz

    z = read_npz(path)
    first_key(z, ("shapes",), path, "save the T x M x 3 sequence with np.savez(path, shapes=...)")
    shapes = np.asarray(z["shapes"], float)
    if shapes.ndim != 3 or shapes.shape[-1] != 3 or shapes.shape[1] < 3:
        raise InputError(f"'shapes' has shape {shapes.shape}, expected T x M x 3 with M >= 3", path=path)
    return shapes


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from geometry.errors import InputError
    from geometry.pose import (
        choose_stable_points,
        mean_frame_neutral_span,
        neutral_reference,
        pose_statistics,
        separate,
    )

    args.out = str(check_output(args.out, [args.shapes], force=args.force, suffix=".npz"))  # numpy adds .npz
    shapes = load_shapes(args.shapes)
    choice = None
    if args.stable == "auto":
        choice = choose_stable_points(shapes)
        stable = choice.indices
    else:
        try:
            stable = [int(v) for v in args.stable.split(",")]
        except ValueError:
            raise InputError(f"--stable {args.stable!r} is not a comma-separated list of indices") from None
    if args.reference == "auto":  # still, at rest and near the mean head orientation (geometry.pose)
        start, stop = mean_frame_neutral_span(shapes, min(args.reference_frames, len(shapes)), stable)
    else:
        try:
            start, stop = (int(v) for v in args.reference.split(":"))
        except ValueError:
            raise InputError(f"--reference {args.reference!r} is not START:END or auto") from None
    try:
        reference = neutral_reference(shapes, start, stop)
    except InputError as e:
        raise InputError(str(e), path=args.shapes) from None
    pose = separate(shapes, reference, stable)
    from capture.outputs import atomic_output

    with atomic_output(args.out) as tmp:
        np.savez(tmp, rotation=pose.angles_deg, translation=pose.translation_mm,
                 deformation=pose.deformation_mm, reference=reference, stable=np.asarray(stable),
                 valid=pose.valid, reference_span=np.array([start, stop]))
    summary = {"frames": pose.counts, "reference_span": [start, stop], "stable": stable,
               "stable_residual_mm_mean": float(np.nanmean(pose.stable_residual_mm)) if pose.valid.any() else None,
               "pose": pose_statistics(pose.angles_deg, pose.translation_mm), "out": args.out}
    if choice is not None:
        summary["stable_choice"] = choice.summary()
    if args.json:
        emit_json(summary)
    else:
        rigid = f" (rigidity {choice.rigidity_mm:.2f} mm, coverage {choice.coverage:.2f})" if choice else ""
        print(f"reference {start}:{stop}, stable points {stable}{rigid}; {pose.counts['posed']}/"
              f"{pose.counts['frames']} frames posed; wrote {args.out}")
    return 0
