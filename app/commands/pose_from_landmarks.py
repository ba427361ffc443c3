"""`headpose pose-from-landmarks LANDMARKS.npz`: head pose from one camera's 2-D landmarks, without a project."""

from __future__ import annotations

import argparse

from app.commands._common import add_force, check_output, emit_json, existing_file, positive_float

COMMAND = "pose-from-landmarks"
HELP = "head pose from one camera's 2-D landmarks (an `export landmarks` .npz) by fitting a 3-D face model"

# per tracked-stream status name: the confidence a frame's points get (0: not used)
STATUS_CONFIDENCE = {"tracked": 1.0, "annotated": 1.0, "corrected": 1.0, "interpolated": 0.5, "uncertain": 0.5,
                     "none": 1.0, "failed": 0.0, "no_face": 0.0, "occluded": 0.0}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("landmarks", type=existing_file,
                   help=".npz from `headpose export landmarks` (landmarks_px T x M x 2, status; optional "
                        "confidence T x M)")
    cam = p.add_mutually_exclusive_group(required=True)
    cam.add_argument("--camera", type=existing_file, help="calibration file (.yaml/.yml/.xml camera, or rig .toml)")
    cam.add_argument("--focal-px", type=positive_float,
                     help="focal length in pixels when there is no calibration (the result is flagged as guessed)")
    p.add_argument("--camera-name", help="which camera of a rig .toml (default: the only or first one)")
    p.add_argument("--image-size", help="WxH of the frames, for the principal point with --focal-px "
                                        "(default: the landmarks' centre)")
    model = p.add_mutually_exclusive_group()
    model.add_argument("--model", type=existing_file,
                       help="face model .npz: reference (M x 3 mm) and optionally shapes (N x M x 3 mm)")
    model.add_argument("--markup", help="use the markup's generic face (default: the file's markup, ibug68)")
    p.add_argument("--fps", type=positive_float, help="frame rate (default: the file's, else 25)")
    p.add_argument("--smoothing-hz", type=float, default=6.0, help="temporal smoothing cut-off (0 = off)")
    p.add_argument("--no-shape", action="store_true", help="fit the rigid pose only (no shape coefficients)")
    p.add_argument("--out", required=True, help="output .npz: rotation, rotation_matrix, translation_mm, "
                                                "rotation_sigma_deg, status, ...")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print a summary as one JSON object")


def read_landmarks(path: str):
    """(landmarks T x M x 2, confidence T x M, fps or None, markup name or None) of an export .npz."""
    import numpy as np

    from geometry.errors import InputError
    from geometry.npz import first_key, read_npz

    z = read_npz(path)
    key = first_key(z, ("landmarks_px", "landmarks"), path,
                    "write it with `headpose export landmarks ... --out FILE.npz`")
    lm = np.asarray(z[key], float)
    status = [str(s) for s in z["status"]] if "status" in z else None
    conf = np.asarray(z["confidence"], float) if "confidence" in z else None
    fps = float(z["fps"]) if "fps" in z else None
    markup = str(z["markup"]) if "markup" in z else None
    if lm.ndim != 3 or lm.shape[-1] != 2 or lm.shape[1] < 4:
        raise InputError(f"landmarks have shape {lm.shape}, expected T x M x 2 with M >= 4", path=path)
    c = np.ones(lm.shape[:2]) if conf is None or conf.shape != lm.shape[:2] else conf
    if status is not None and len(status) == len(lm):
        c = c * np.array([STATUS_CONFIDENCE.get(s, 1.0) for s in status])[:, None]
    return lm, c, fps, markup


def camera_for(args: argparse.Namespace, lm) -> tuple:
    """(Camera, focal guessed?) from --camera or --focal-px (principal point from --image-size or the points)."""
    import numpy as np

    from geometry.errors import InputError
    from geometry.monocular import guessed_camera

    if args.camera:
        from capture.calibration_io import read_any

        cams = read_any(args.camera)
        name = args.camera_name or next(iter(cams))
        if name not in cams:
            raise InputError(f"no camera {name!r} in the calibration", path=args.camera,
                             hint=f"cameras: {', '.join(cams)}")
        return cams[name], False
    if args.image_size:
        try:
            w, h = (float(v) for v in args.image_size.lower().split("x"))
        except ValueError:
            raise InputError(f"--image-size {args.image_size!r} is not WxH (e.g. 720x576)") from None
    else:
        pts = lm[np.isfinite(lm).all(-1)]
        if not len(pts):
            raise InputError("no finite landmarks to place the principal point from", hint="give --image-size")
        centre = (pts.min(0) + pts.max(0)) / 2
        w, h = 2 * centre + 1
    return guessed_camera(w, h, args.focal_px), True


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from geometry.errors import InputError
    from geometry.face_model import load
    from geometry.monocular import STATUS_NAMES, MonoSettings, fit
    from tracking.face_models import generic_model

    check_output(args.out, [args.landmarks, args.camera, args.model], force=args.force)
    lm, conf, fps, markup = read_landmarks(args.landmarks)
    cam, guessed = camera_for(args, lm)
    model = load(args.model) if args.model else generic_model(args.markup or markup or "ibug68")
    if model.n_points != lm.shape[1]:
        raise InputError(f"the landmarks have {lm.shape[1]} points but the face model has {model.n_points}",
                         path=args.landmarks, hint="use a model of the same markup (--model)")
    fps = float(args.fps or fps or 25.0)
    if args.smoothing_hz < 0:
        raise InputError("--smoothing-hz must be >= 0")
    pose = fit(lm, cam, model, conf, fps, MonoSettings(smoothing_hz=args.smoothing_hz, shape=not args.no_shape))
    try:
        np.savez(args.out, rotation=pose.angles_deg, rotation_matrix=pose.rotation_matrix,
                 translation_mm=pose.translation_mm, rotation_sigma_deg=pose.rotation_sigma_deg,
                 translation_sigma_mm=pose.translation_sigma_mm,
                 status=np.array([STATUS_NAMES[int(s)] for s in pose.status]), reproj_err_px=pose.reproj_err_px,
                 coefficients=pose.coefficients, focal_guessed=np.array(guessed), fps=np.array(fps))
    except OSError as e:
        raise InputError(f"cannot write ({e.strerror})", path=args.out) from None
    summary = {**pose.summary(), "focal_guessed": guessed, "focal_px": float(cam.K[0, 0]), "out": args.out}
    if args.json:
        emit_json(summary)
    else:
        flag = " (focal length guessed)" if guessed else ""
        print(f"{summary['frames']} frames, {100 * summary['share_ok']:.1f} % ok, reprojection "
              f"{summary['reproj_err_px_mean'] or float('nan'):.2f} px{flag}; wrote {args.out}")
    return 0
