"""Benchmark: AAM fits/s (tracking setting) and tracking cost vs decoding, against a reference fitter.

On a generated demo project (tiny by default; --size demo for the demo resolution) one AAM is built for a
camera from ground-truth labels of extreme-pose frames, as the demo does. Then, on one core:
  * ours: tracking.aam.fit.Fitter, finest level only, initialised from the previous frame's truth;
  * reference: the same model fitted the straightforward way — skimage's PiecewiseAffineTransform +
    skimage.transform.warp each iteration and a least-squares solve of the projected steepest-descent
    images each iteration (no precomputed inverse Hessian), additive parameter update;
  * the whole stream tracked by tracking.tracker.Tracker vs decoding the same video (twice is the budget).
Prints fits/s of both, their ratio, and mean landmark error of both against the truth (a fast fit that
lands elsewhere would not count).
Run: .venv/bin/python bench/aam.py [--size tiny|demo] [--frames 200]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402


def reference_fit(model, level, image_canvas: np.ndarray, init_canvas: np.ndarray, iters: int) -> np.ndarray:
    """A plain project-out fit at one level in canvas coordinates with skimage warps and per-iteration lstsq."""
    from skimage.transform import PiecewiseAffineTransform, warp

    lv = level
    h, w = lv.hw
    mask = lv.warp.selected
    app = model.levels[lv.level]
    gy, gx = np.gradient(app.mean_image.astype(np.float64), axis=(0, 1))
    gxm, gym = gx[mask], gy[mask]
    Qx, Qy = lv.Q[0::2], lv.Q[1::2]
    sd = (gxm[:, :, None] * (lv.warp.B @ Qx)[:, None, :] + gym[:, :, None] * (lv.warp.B @ Qy)[:, None, :])
    sd = sd.reshape(-1, lv.Q.shape[1])
    sd -= lv.U.T @ (lv.U @ sd)
    a0 = lv.a0.astype(np.float64)
    s0 = lv.s0
    p = lv.Q.T @ (init_canvas - s0).ravel()
    img = image_canvas.astype(np.float64)
    for _ in range(iters):
        shape = s0 + (lv.Q @ p).reshape(-1, 2)
        tform = PiecewiseAffineTransform()
        tform.estimate(s0, shape)  # maps reference coords -> image coords (skimage's inverse map)
        warped = warp(img, tform, output_shape=(h, w), order=1, preserve_range=True)
        sample = warped[mask].reshape(-1)
        err = sample - a0
        err -= lv.U.T @ (lv.U @ err)
        dp, *_ = np.linalg.lstsq(sd, err, rcond=None)
        p = p - dp
        if float(dp @ dp) < 1e-6:
            break
    return s0 + (lv.Q @ p).reshape(-1, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", default="tiny", choices=("tiny", "demo"))
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--project", help="an existing generated demo project (skips generation)")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from app.jobs.track import choose_training_frames, demo_annotation
    from capture import groundtruth
    from capture.media import VideoReader
    from capture.project import Project
    from capture.synthetic import generate
    from tracking.aam.build import build
    from tracking.aam.fit import Fitter
    from tracking.aam.model import apply_affine, canvas
    from tracking.tracker import Tracker

    if args.project:
        project = Project.open(args.project)
    else:
        out = Path(tempfile.mkdtemp()) / "bench"
        print(f"generating the {args.size} demo project ...", file=sys.stderr)
        project = generate(out, size=args.size, seed=0)
    gt = groundtruth.load(project.root)
    take, cam = sorted(project.config.takes)[0], "A_centre"
    ref = project.take(take).cameras[cam]
    labels, usable = demo_annotation(gt, take, cam, "A")
    train = choose_training_frames(gt.pose[take]["A"], usable, 8)
    reader = VideoReader(project.resolve(ref.path))
    off = int(ref.offset_frames)
    model = build([reader.frame(f - off) for f in train], labels[train])
    frames = [f for f in np.flatnonzero(usable) if f - 1 >= off and usable[f - 1]][: args.frames]
    images = {f: reader.frame(f - off) for f in frames}
    fitter = Fitter(model)

    t0 = time.perf_counter()
    ours = [fitter.fit(images[f], labels[f - 1], start_level=0, max_iters=(12,) * 4).shape for f in frames]
    t_ours = time.perf_counter() - t0
    e_ours = np.mean([np.linalg.norm(s - labels[f], axis=-1).mean() for s, f in zip(ours, frames)])

    lv0 = fitter.levels[0]
    n_ref = min(len(frames), 40)
    t0 = time.perf_counter()
    ref_shapes = []
    for f in frames[:n_ref]:
        feats, A = canvas(model, images[f], labels[f - 1])
        init_c = apply_affine(A, labels[f - 1])
        s_c = reference_fit(model, lv0, feats[0][..., 0] if feats[0].ndim == 3 else feats[0], init_c, 12)
        ref_shapes.append(apply_affine(np.linalg.inv(np.vstack([A, [0, 0, 1]]))[:2], s_c))
    t_ref = time.perf_counter() - t0
    e_ref = np.mean([np.linalg.norm(s - labels[f], axis=-1).mean() for s, f in zip(ref_shapes, frames)])

    fps_ours, fps_ref = len(frames) / t_ours, n_ref / t_ref
    h, w = reader.height, reader.width
    print(f"frames {w}x{h}, face ~{np.ptp(labels[frames[0]], axis=0).max():.0f} px, model "
          f"{len(model.shape_var)} shape / {model.levels[0].modes.shape[0]} appearance modes")
    print(f"ours      {fps_ours:8.1f} fits/s   mean error {e_ours:.3f} px  ({len(frames)} fits)")
    print(f"reference {fps_ref:8.1f} fits/s   mean error {e_ref:.3f} px  ({n_ref} fits)")
    print(f"ratio ours/reference: {fps_ours / fps_ref:.1f}x; target >= 300 fits/s: "
          f"{'met' if fps_ours >= 300 else 'NOT met'}; thesis 10 fps -> {fps_ours / 10:.0f}x")

    class Stream:
        def __len__(self):
            return len(reader)

        def frame(self, i):
            return reader.frame(i)

    t0 = time.perf_counter()
    for i in range(len(reader)):
        reader.frame(i)
    t_decode = time.perf_counter() - t0
    reader2 = VideoReader(project.resolve(ref.path))

    class Fresh(Stream):
        def frame(self, i):
            return reader2.frame(i)

    init = labels[off]
    t0 = time.perf_counter()
    res = Tracker(model).track(Fresh(), init=init)
    t_track = time.perf_counter() - t0
    print(f"stream of {len(reader)} frames: decode {t_decode:.2f} s, track (decode included) {t_track:.2f} s "
          f"= {t_track / t_decode:.2f}x decoding (budget 2x); {res.counts()}")


if __name__ == "__main__":
    main()
