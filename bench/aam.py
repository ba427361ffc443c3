"""Benchmark: AAM fits/s (tracking setting) and tracking cost vs decoding, against a reference fitter.

On a generated demo project (tiny by default; --size demo for the demo resolution, 360x640; --size full for
the real footage's 720x1280: the demo stream upscaled 2x and re-encoded with the generator's codec, labels
scaled with it) one AAM is built for a camera from ground-truth labels of extreme-pose and open-mouth frames,
as the demo does. Then, on one core:
  * ours: the tracker's frame-to-frame fit (tracking.aam.fit.Fitter.track: finest level, plain project-out
    steps, the tracker's iteration budget and tolerance), initialised from the previous frame's truth;
  * reference: the same model fitted the straightforward way — skimage's PiecewiseAffineTransform +
    skimage.transform.warp each iteration and a least-squares solve of the projected steepest-descent
    images each iteration (no precomputed inverse Hessian), additive parameter update;
  * the whole stream tracked end to end as the tracking job does it (app.jobs.track.open_video +
    tracking.tracker.Tracker, decoding included) vs decoding the same video to BGR, as every other stage
    reads it (twice is the budget); decoding as tracking does (the luma plane, no conversion) is printed
    beside it. The three
    runs alternate, three rounds, and each one's best round is kept (the machine is shared).
Prints fits/s of both, their ratio, and mean landmark error of both against the truth (a fast fit that
lands elsewhere would not count), then the stream's statuses and its tracked frames' error.
Run: .venv/bin/python bench/aam.py [--size tiny|demo|full] [--frames 200] [--project DIR]

--real: the real in-the-wild faces of ../shared/data/faces/300w-afw (337 faces, manual iBUG 68 labels), in
two folds (faces of one photo stay in one fold): a model is built from one fold plus its mirror images and
fitted to the other fold, every fit started from the labels moved by a random similarity of 5 % of the face
size (fixed seed), and once more from face detection alone (dlib's HOG detector when `import dlib` works,
else the cascades: the model's mean shape in the box). NME is the mean point error over the outer-eye-corner
distance (points 36 and 45). Side by side, on one core: ours (tracking.aam.fit.Fitter, learnt cascade),
the plain project-out fitter (the same model without its cascade, 30 iterations a level, like menpofit's
holistic project-out) and the straightforward reference fitter above (finest level, on the first
--ref-faces faces of each fold). Then a build from 870 faces: the 337, their mirrors and similarity-jittered
copies (rotation 5 deg, scale 5 %, shift 3 % of the face, random) to make up the number.
Run: .venv/bin/python bench/aam.py --real [--ref-faces 15]
--init detect: only the detection starts, each as `aam fit --init detect` makes it (app.jobs.aam.detect_start
and fit_start): dlib's generic 68 landmarks (with the landmarks extra), and the mean shape in the dlib box
(best of 7 restarts; one start beside it).
Measured (shared 2-core machine at a load of ~20, fits per CPU second of one thread): ours NME 0.115 -> 0.048
(median 0.036), 95 % improved, 97 % converged, 110-131 fits/s (137 on a quieter machine); plain project-out 0.128,
32 % improved; reference 0.148 (30 fits), 1 fit/s; from the generic landmarks 0.040 -> 0.043 (8 % improved:
dlib's predictor was trained on 300-W, AFW included; before the start correction, which bench/aam_detect.py
measures), from dlib boxes 0.176 -> 0.084 with 7 restarts (16 fits/s),
0.102 from one; the 870-face build 14.5 CPU s.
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
        tform = PiecewiseAffineTransform.from_estimate(s0, shape)  # reference -> image coords (skimage's inverse map)
        warped = warp(img, tform, output_shape=(h, w), order=1, preserve_range=True)
        sample = warped[mask].reshape(-1)
        err = sample - a0
        err -= lv.U.T @ (lv.U @ err)
        dp, *_ = np.linalg.lstsq(sd, err, rcond=None)
        p = p - dp
        if float(dp @ dp) < 1e-6:
            break
    return s0 + (lv.Q @ p).reshape(-1, 2)


def upscaled(reader, labels: np.ndarray, out: Path, factor: int = 2):
    """The stream re-encoded `factor` times larger (H.264, as generated) and its labels scaled to match."""
    import cv2

    from capture.media import VideoReader, write_video

    frames = (cv2.resize(reader.frame(i), None, fx=factor, fy=factor, interpolation=cv2.INTER_CUBIC)
              for i in range(len(reader)))
    write_video(out, frames, reader.fps, codec="h264")
    # pixel centres: x_big = factor * x + (factor - 1) / 2
    return VideoReader(out), labels * factor + (factor - 1) / 2.0


def best_of(rounds: int, runs: dict):
    """Each named run's shortest wall and CPU times (s) over `rounds` alternating rounds, and its last result.

    CPU time is the process's (all its threads: the decoder's frame threads too), the fairer measure of cost
    on a shared machine; wall time is what a user waits.
    """
    wall = {k: np.inf for k in runs}
    cpu = {k: np.inf for k in runs}
    results = {}
    for _ in range(rounds):
        for k, fn in runs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            results[k] = fn()
            wall[k] = min(wall[k], time.perf_counter() - t0)
            cpu[k] = min(cpu[k], time.process_time() - c0)
    return wall, cpu, results


AFW = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faces" / "300w-afw"


def load_afw(root: Path = AFW) -> tuple[list[str], list[np.ndarray], np.ndarray]:
    """Names, BGR images and (n, 68, 2) landmarks (0-based px) of the AFW faces."""
    import cv2

    from tracking.markup import read_pts

    pts = sorted(root.glob("*.pts"))
    return [p.stem for p in pts], [cv2.imread(str(p.with_suffix(".jpg"))) for p in pts], \
        np.stack([read_pts(p) for p in pts])


def jittered(images: list, shapes: np.ndarray, n: int, rng: np.random.Generator) -> tuple[list, np.ndarray]:
    """n similarity-jittered copies (rotation 5 deg, scale 5 %, shift 3 % of the face, random) of random faces."""
    import cv2

    out_i, out_s = [], []
    for j in rng.integers(0, len(images), n):
        img, s = images[j], shapes[j]
        c = s.mean(0)
        size = float(np.ptp(s, axis=0).max())
        A = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), rng.normal(0, 5), 1 + rng.normal(0, 0.05))
        A[:, 2] += rng.normal(0, 0.03 * size, 2)
        out_i.append(cv2.warpAffine(img, A, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REFLECT))
        out_s.append(s @ A[:, :2].T + A[:, 2])
    return out_i, np.stack(out_s)


def nme(shape: np.ndarray, truth: np.ndarray) -> float:
    """Mean point error over the outer-eye-corner distance (iBUG points 36 and 45)."""
    return float(np.linalg.norm(shape - truth, axis=1).mean() / np.linalg.norm(truth[36] - truth[45]))


def score(fit, images: list, truths: np.ndarray, starts: list) -> dict:
    """Fit every face from its start with fit(image, start) -> FitResult-like; NME, improvement, fits per CPU s."""
    rows = []
    t0 = time.process_time()  # CPU time of this single-threaded process: one core's worth, on a shared machine
    for img, gt, st in zip(images, truths, starts, strict=True):
        r = fit(img, st)
        rows.append((nme(st, gt), nme(r.shape, gt), bool(getattr(r, "converged", False))))
    dt = time.process_time() - t0
    a = np.array(rows, float)
    return {"n": len(rows), "nme_init": a[:, 0].mean(), "nme": a[:, 1].mean(), "nme_median": np.median(a[:, 1]),
            "improved": float(np.mean(a[:, 1] < a[:, 0])), "converged": float(a[:, 2].mean()),
            "fits_per_s": len(rows) / dt}


class _RefResult:
    """The reference fitter's outcome in the FitResult shape (no convergence report)."""

    def __init__(self, shape: np.ndarray) -> None:
        self.shape = shape


def _reference(model, fitter):
    """fit(image, start) with the straightforward reference fitter (finest level, 12 iterations)."""
    from tracking.aam.model import apply_affine, canvas, invert_affine

    def fit(img, start):
        feats, A = canvas(model, img, start, n_levels=1)
        f0 = feats[0][..., 0] if feats[0].shape[2] == 1 else feats[0]
        return _RefResult(apply_affine(invert_affine(A), reference_fit(model, fitter.levels[0], f0,
                                                                      apply_affine(A, start), 12)))
    return fit


def real_main(args) -> None:
    """The real-face protocol (see the module doc): accuracy, rates and build times side by side."""
    import zlib

    import cv2

    from app.jobs.aam import detect_start, fit_start
    from tracking import generic_landmarks
    from tracking.aam.build import build, mirrored
    from tracking.aam.fit import Fitter, perturb
    from tracking.detect import calibrate_boxes, initial_detector
    from tracking.markup import IBUG68

    cv2.setNumThreads(1)
    if not AFW.is_dir():
        sys.exit(f"{AFW} is not present")
    names, images, shapes = load_afw()
    photo = np.array([zlib.crc32(n.rsplit("_", 1)[0].encode()) % 2 for n in names])
    detector = initial_detector()
    results: dict[str, list] = {}
    builds = []
    for fold in (0, 1):
        tr, te = np.flatnonzero(photo != fold), np.flatnonzero(photo == fold)
        m_img, m_s = mirrored([images[i] for i in tr], shapes[tr])
        t0 = time.process_time()
        model = build([images[i] for i in tr] + m_img, np.concatenate([shapes[tr], m_s]), markup=IBUG68,
                      features="igo", levels=2)
        builds.append((2 * len(tr), time.process_time() - t0))
        calibrate_boxes(model, [images[i] for i in tr], shapes[tr], detector)
        rng = np.random.default_rng(fold)
        imgs, gts = [images[i] for i in te], shapes[te]
        ours = Fitter(model)
        if args.init != "detect":
            starts = [perturb(g, 0.05, rng) for g in gts]
            plain = Fitter(model, max_iters=30, cascade=False)
            k = min(args.ref_faces, len(te))
            for name, fit, sel in (("ours", ours.fit, slice(None)), ("project-out", plain.fit, slice(None)),
                                   ("reference", _reference(model, ours), slice(0, k))):
                results.setdefault(name, []).append(score(fit, imgs[sel], gts[sel], starts[sel]))
        if args.init == "perturb":
            continue
        for use in ("landmarks", "box") if generic_landmarks.available() else ("box",):
            start, how = detect_start(model, use)
            found = [(img, g, st) for img, g in zip(imgs, gts, strict=True) if (st := start(img, g)) is not None]
            fits = {f"ours, {use} start": lambda img, st, f=ours, h=how: fit_start(f, img, st, h)}
            if use == "box":
                fits["ours, box, one start"] = ours.fit
            for name, fit in fits.items():
                results.setdefault(name, []).append(
                    score(fit, [f[0] for f in found], np.array([f[1] for f in found]), [f[2] for f in found]))
            print(f"fold {fold}: {how}: {len(found)} of {len(te)} faces found", file=sys.stderr)
    print(f"real faces: {len(names)} AFW faces in two folds; models from {builds[0][0]} and {builds[1][0]} faces "
          f"(a fold and its mirror images), built in {builds[0][1]:.1f} and {builds[1][1]:.1f} CPU s")
    print(f"{'fitter':24s} {'fits':>5s} {'nme_init':>8s} {'nme':>7s} {'median':>7s} {'improved':>8s} "
          f"{'converged':>9s} {'fits/CPU s':>10s}")
    for name, folds in results.items():
        n = sum(f["n"] for f in folds)
        w = [f["n"] / n for f in folds]
        avg = {k: sum(wi * f[k] for wi, f in zip(w, folds, strict=True)) for k in folds[0] if k != "n"}
        print(f"{name:24s} {n:5d} {avg['nme_init']:8.4f} {avg['nme']:7.4f} {avg['nme_median']:7.4f} "
              f"{100 * avg['improved']:7.0f}% {100 * avg['converged']:8.0f}% {avg['fits_per_s']:10.1f}")
    rate = {k: np.mean([f["fits_per_s"] for f in v]) for k, v in results.items()}
    if "reference" in rate:
        print(f"ratio ours/reference fits/s: {rate['ours'] / rate['reference']:.0f}x; "
              f"ours/project-out: {rate['ours'] / rate['project-out']:.1f}x")
    if args.init == "detect":
        return
    m_img, m_s = mirrored(images, shapes)
    j_img, j_s = jittered(images, shapes, 870 - 2 * len(images), np.random.default_rng(2))
    t0, c0 = time.perf_counter(), time.process_time()
    build(images + m_img + j_img, np.concatenate([shapes, m_s, j_s]), markup=IBUG68, features="igo", levels=2)
    print(f"build from 870 faces (337 + mirrors + {len(j_img)} jittered copies): {time.perf_counter() - t0:.1f} s "
          f"wall, {time.process_time() - c0:.1f} s CPU on one thread (target <= 60 s on 2 cores)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--real", action="store_true", help="the real-face protocol on ../shared/data/faces/300w-afw")
    ap.add_argument("--init", default="all", choices=("all", "perturb", "detect"),
                    help="--real: the 5 %% perturbation starts, the face detection starts (generic landmarks "
                         "where the landmarks extra is installed, and the box + mean shape), or both")
    ap.add_argument("--ref-faces", type=int, default=15, help="--real: faces per fold the reference fitter fits")
    ap.add_argument("--size", default="tiny", choices=("tiny", "demo", "full"))
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--project", help="an existing generated demo project (skips generation)")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if args.real:
        real_main(args)
        return
    from app.demo.annotation import choose_training_frames
    from app.demo.scoring.tracking import demo_annotation
    from app.jobs.track import open_video
    from capture import groundtruth
    from capture.media import VideoReader
    from capture.project import Project
    from capture.store import STATUS
    from capture.synthetic import generate
    from tracking.aam.build import build
    from tracking.aam.model import apply_affine, canvas
    from tracking.detect import calibrate_boxes
    from tracking.tracker import Tracker

    tmp = Path(tempfile.mkdtemp())
    if args.project:
        project = Project.open(args.project)
    else:
        size = "demo" if args.size == "full" else args.size
        print(f"generating the {size} demo project ...", file=sys.stderr)
        project = generate(tmp / "bench", size=size, seed=0)
    gt = groundtruth.load(project.root)
    take, cam = sorted(project.config.takes)[0], "A_centre"
    ref = project.take(take).cameras[cam]
    labels, usable = demo_annotation(gt, take, cam, "A")
    truth = gt.landmarks2d[take][cam]
    video = project.resolve(ref.path)
    reader = VideoReader(video)
    if args.size == "full" and reader.height < 1280:
        print("upscaling the stream to 720x1280 ...", file=sys.stderr)
        reader, labels = upscaled(reader, labels, tmp / "full.mkv")
        truth = truth * 2 + 0.5
        video = tmp / "full.mkv"
    train = choose_training_frames(gt.pose[take]["A"], usable, 8, labels, 4)
    off = int(ref.offset_frames)
    train_images = [reader.frame(f - off) for f in train]
    model = build(train_images, labels[train])
    calibrate_boxes(model, train_images, labels[train])
    frames = [f for f in np.flatnonzero(usable) if f - 1 >= off and usable[f - 1]][: args.frames]
    images = {f: reader.frame(f - off) for f in frames}
    tracker = Tracker(model)
    fitter, opt = tracker.fitter, tracker.opt

    t0 = time.perf_counter()  # the tracker's frame-to-frame fit: finest level, no cascade, its budget and tolerance
    ours = [fitter.track(images[f], labels[f - 1], opt.track_iters, opt.track_tol_px).shape for f in frames]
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

    n = len(reader)

    def decode(pixel_format: str):
        """Decode every frame of a freshly opened reader (as tracking opens it for "luma")."""
        with (open_video(video) if pixel_format == "luma" else VideoReader(video, pixel_format=pixel_format)) as r:
            for i in range(n):
                r.frame(i)

    class Stream:
        """The video on the take clock (frames before the camera started are never asked for)."""

        def __init__(self, r) -> None:
            self.r = r

        def __len__(self) -> int:
            return n + off

        @property
        def grey_levels(self) -> tuple[int, int]:
            return self.r.grey_levels

        def frame(self, i: int) -> np.ndarray:
            return self.r.frame(i - off)

    def track():
        """Open, decode and track the whole stream as the tracking job does."""
        with open_video(video) as r:
            return Tracker(model).track(Stream(r), start=off, init=labels[off])

    wall, cpu, results = best_of(args.rounds, {"bgr": lambda: decode("bgr24"), "grey": lambda: decode("luma"),
                                               "track": track})
    res = results["track"]
    tracked = res.status[off:off + n] == STATUS["tracked"]
    d = np.linalg.norm(res.landmarks[off:off + n] - truth[off:off + n], axis=-1)
    err = d[tracked[:, None] & gt.visible[take][cam][off:off + n]]
    bad = (gt.occluded[take][cam] | ~gt.in_frame[take][cam])[off:off + n]
    ms = {k: {m: t[k] / n * 1e3 for m, t in (("wall", wall), ("cpu", cpu))} for k in wall}
    print(f"stream of {n} frames {w}x{h}, ms/frame wall | cpu: decode to BGR {ms['bgr']['wall']:.2f} | "
          f"{ms['bgr']['cpu']:.2f}, to luma {ms['grey']['wall']:.2f} | {ms['grey']['cpu']:.2f}; "
          f"track end to end {ms['track']['wall']:.2f} | {ms['track']['cpu']:.2f}")
    for m, t in (("cpu", cpu), ("wall", wall)):
        print(f"tracking cost ({m} time) = {t['track'] / t['bgr']:.2f}x decoding to BGR (budget 2x: "
              f"{'met' if t['track'] < 2 * t['bgr'] else 'NOT met'}), {t['track'] / t['grey']:.2f}x decoding to luma")
    rate = res.fits / max(res.fit_seconds, 1e-9)
    print(f"statuses {res.counts()}; tracked-frame error {err.mean():.3f} px mean; bad frames marked tracked: "
          f"{int((tracked & bad).sum())} of {int(bad.sum())}; fits {res.fits} ({rate:.0f}/s)")


if __name__ == "__main__":
    main()
