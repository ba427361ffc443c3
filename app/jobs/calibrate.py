"""The calibration stage as a job: detect the board in every camera's footage (in parallel), solve the rig,
and save it to the store (or a file).

Used alike by `headpose calibrate` (project or standalone form), the Calibration panel and `headpose demo`.
"""

from __future__ import annotations

import glob
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np

from app.jobs.base import JobContext, die_with_parent
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from geometry.board import (
    DEFAULT_MAX_EDGE_WIDTH_PX,
    Charuco,
    blur_score,
    detect,
    detect_charuco,
    guess_board_size,
    mark_blurred,
    to_gray,
)
from geometry.calibrate import CalibOptions, RigSolution, solve_rig
from geometry.errors import InputError
from geometry.rotations import matrix_to_rodrigues

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}
CHUNK_FRAMES = 24
REJECTED = ("not found", "blurred", "partial", "outlier", "excluded")


@dataclass
class Source:
    """One camera's calibration footage: a video or a list of images; common frame = local + offset."""

    name: str
    video: str | None = None
    images: list[str] = field(default_factory=list)
    offset: int = 0

    def __post_init__(self) -> None:
        self._size: tuple[int, int] | None = None
        self._count: int | None = None

    @property
    def count(self) -> int:
        """Number of frames."""
        if self._count is None:
            self._probe()
        return int(self._count)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) px."""
        if self._size is None:
            self._probe()
        return self._size

    def _probe(self) -> None:
        """Read the frame count and size once."""
        if self.video is not None:
            from capture.media import VideoReader

            with VideoReader(self.video) as r:
                self._count, self._size = len(r), tuple(r.size)
        else:
            img = read_image(self.images[0])
            self._count, self._size = len(self.images), (img.shape[1], img.shape[0])

    def label(self, local: int) -> str:
        """Human name of a frame: the image's file name, or 'frame N' of the video."""
        return Path(self.images[local]).name if self.video is None else f"frame {local}"

    def where(self) -> str:
        """The footage's path for messages."""
        return self.video if self.video is not None else str(Path(self.images[0]).parent)


def read_image(path: str) -> np.ndarray:
    """Grey image from a file (InputError when unreadable)."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError("not a readable image", path=path, hint="remove it or replace it with a PNG/JPEG")
    return img


def source_from_spec(name: str, spec: str) -> Source:
    """A Source from a CLI spec: a glob, a folder of images, one image, or a video file."""
    p = Path(spec)
    if any(ch in spec for ch in "*?["):
        files = sorted(f for f in glob.glob(spec) if Path(f).suffix.lower() in IMAGE_SUFFIXES)
    elif p.is_dir():
        files = sorted(str(f) for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    elif p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
        files = [str(p)]
    elif p.is_file():
        return Source(name, video=str(p))
    else:
        raise InputError(f"camera {name}: no such file or folder", path=spec,
                         hint="give a video file, a folder of images or a quoted glob like 'left*.jpg'")
    if not files:
        raise InputError(f"camera {name}: no images match", path=spec, hint="check the pattern and the folder")
    return Source(name, images=files)


# -- detection, in parallel over chunks of frames -------------------------------------------------------

def _detect_chunk(task: tuple) -> list[tuple[int, np.ndarray | None, float, str | None]]:
    """Worker: detect the board in frames `locals_` of one source (sequential decoding inside a chunk)."""
    video, images, locals_, cols, rows, max_edge, charuco = task

    def one(img: np.ndarray, k: int, i: int) -> tuple:
        d = (detect_charuco(img, charuco) if charuco is not None
             else detect(img, cols, rows, max_edge_width_px=max_edge))
        return i, d.corners, d.sharpness_px, d.reason, _blur(d, img, k), d.ids

    if video is not None:
        from capture.media import VideoReader

        with VideoReader(video) as reader:
            return [one(reader.frame(i), k, i) for k, i in enumerate(locals_)]
    return [one(read_image(images[i]), k, i) for k, i in enumerate(locals_)]


def _blur(d, img: np.ndarray, k: int) -> float:
    """Whole-frame blur: measured for every not-found frame and every 4th found one (the reference)."""
    if d.corners is None:
        return d.blur
    return blur_score(to_gray(img)) if k % 4 == 0 else float("nan")


@dataclass
class Detections:
    """Per camera, per common frame: corners (None when not found), sharpness, verdict, view label."""

    frames: list[int]
    corners: dict[str, list[np.ndarray | None]]
    sharpness: dict[str, list[float]]
    reasons: dict[str, list[str | None]]
    labels: dict[str, list[str]]
    ids: dict[str, list[np.ndarray | None]] = field(default_factory=dict)  # ChArUco: board point ids


def detect_all(ctx: JobContext, sources: list[Source], cols: int, rows: int, *, stride: int = 1,
               workers: int | None = None, max_edge_width_px: float = DEFAULT_MAX_EDGE_WIDTH_PX,
               charuco: Charuco | None = None) -> Detections:
    """Detect the board (a chequerboard, or `charuco`) in every `stride`-th common frame of every source,
    on all cores, in a fixed order."""
    tasks, owners = [], []
    for s in sources:
        local = [i for i in range(s.count) if (i + s.offset) % stride == 0]
        for k in range(0, len(local), CHUNK_FRAMES):
            tasks.append((s.video, s.images, local[k:k + CHUNK_FRAMES], cols, rows, max_edge_width_px, charuco))
            owners.append(s.name)
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(tasks)))
    results: list[list] = [[] for _ in tasks]
    ctx.report(0.0, f"detecting the board in {sum(len(t[2]) for t in tasks)} frames")
    if n_workers == 1:
        for k, t in enumerate(tasks):
            results[k] = _detect_chunk(t)
            ctx.report((k + 1) / len(tasks), f"detecting {owners[k]}")
    else:
        with ProcessPoolExecutor(n_workers, mp_context=_mp_context(), initializer=die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(_detect_chunk, t) for t in tasks]
            try:
                for k, fut in enumerate(futures):
                    results[k] = fut.result()
                    ctx.report((k + 1) / len(tasks), f"detecting {owners[k]}")
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    return _assemble(sources, owners, results)


def _mp_context():
    """fork when this process runs a single thread (fast, works from any script), spawn otherwise (safe
    beside the GUI's or a job runner's threads). A Qt worker thread (the GUI's JobRunner) is no Python thread
    and not counted by active_count: a fork from it copied a decoder's slice threads' state, and the child
    hung freeing it, so only the main thread forks."""
    import multiprocessing as mp
    import threading

    alone = threading.active_count() == 1 and threading.current_thread() is threading.main_thread()
    if "fork" in mp.get_all_start_methods() and alone:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _assemble(sources: list[Source], owners: list[str], results: list[list]) -> Detections:
    """Put every camera's detections on the common frame axis (missing frames: 'not found')."""
    per = {s.name: {} for s in sources}
    for name, chunk in zip(owners, results):
        per[name].update({i: r for i, *r in chunk})
    offsets = {s.name: s.offset for s in sources}
    frames = sorted({i + offsets[n] for n, d in per.items() for i in d})
    det = Detections(frames, {}, {}, {}, {})
    for s in sources:
        d, o = per[s.name], s.offset
        det.corners[s.name] = [d[f - o][0] if f - o in d else None for f in frames]
        det.sharpness[s.name] = [d[f - o][1] if f - o in d else float("nan") for f in frames]
        reasons = [d[f - o][2] if f - o in d else "not found" for f in frames]
        blur = [d[f - o][3] if f - o in d else float("nan") for f in frames]
        ref = [b for b, c in zip(blur, det_corners(d, frames, o)) if c is not None and np.isfinite(b)]
        det.reasons[s.name] = mark_blurred(reasons, blur, float(np.median(ref)) if ref else None)
        det.labels[s.name] = [s.label(f - o) if f - o in d else f"frame {f - o}" for f in frames]
        det.ids[s.name] = [d[f - o][4] if f - o in d else None for f in frames]
    return det


def det_corners(d: dict, frames: list[int], offset: int) -> list:
    """Corners per common frame from one source's {local: result} map."""
    return [d[f - offset][0] if f - offset in d else None for f in frames]


def check_found(sources: list[Source], det: Detections, cols: int, rows: int, charuco: Charuco | None = None,
                ) -> None:
    """InputError for a camera that never saw the board (with the board size it seems to be instead)."""
    for s in sources:
        if any(c is not None for c in det.corners[s.name]):
            continue
        if charuco is not None:
            raise InputError(f"camera {s.name}: no ChArUco corner was identified in frames 0-{s.count - 1}",
                             path=s.where(), hint="check the board's squares, marker size and dictionary "
                             f"(now {charuco.cols + 1}x{charuco.rows + 1} squares, {charuco.dictionary})")
        probe = np.linspace(0, s.count - 1, min(6, s.count)).astype(int)
        guess = None
        for i in probe:
            img = read_image(s.images[i]) if s.video is None else _video_frame(s.video, int(i))
            guess = guess_board_size(to_gray(img))
            if guess:
                break
        guess = tuple(sorted(guess, reverse=True)) if guess else None
        hint = (f"a {guess[0]}x{guess[1]} inner-corner board is visible: try --board {guess[0]}x{guess[1]}"
                if guess and set(guess) != {cols, rows} else
                "a wrong inner-corner count is the usual cause (count the inner corners, not the squares); "
                "otherwise check that the footage shows the board")
        raise InputError(f"camera {s.name}: the {cols}x{rows} inner-corner board was never found in frames "
                         f"0-{s.count - 1}", path=s.where(), hint=hint)


def _video_frame(path: str, i: int) -> np.ndarray:
    """One frame of a video."""
    from capture.media import VideoReader

    with VideoReader(path) as r:
        return r.frame(i)


# -- solving and reporting ------------------------------------------------------------------------------

def solve(ctx: JobContext, sources: list[Source], det: Detections, cols: int, rows: int, square_mm: float,
          pairs: list[tuple[str, str]], *, options: CalibOptions | None = None, max_views: int = 30,
          excluded: dict[str, list[int]] | None = None) -> RigSolution:
    """Solve intrinsics, pairs and the rig from detections; `excluded` {camera: [common frames]} left out."""
    reasons = {c: list(r) for c, r in det.reasons.items()}
    for cam, frames in (excluded or {}).items():
        for f in frames:
            if cam in reasons and f in det.frames:
                reasons[cam][det.frames.index(f)] = "excluded"
    names = [s.name for s in sources]
    for a, b in pairs:
        for c in (a, b):
            if c not in names:
                raise InputError(f"pair {a}-{b} names camera {c!r}, which has no footage",
                                 hint=f"cameras are {', '.join(names)}")
    return solve_rig({n: det.corners[n] for n in names}, {n: reasons[n] for n in names},
                     {s.name: s.size for s in sources}, cols, rows, square_mm, pairs, options=options,
                     max_views=max_views, progress=ctx.report, ids=_ids(det, names))


def _ids(det: Detections, names: list[str]) -> dict[str, list[np.ndarray | None]] | None:
    """The detections' ChArUco point ids per camera, or None for whole chequerboards."""
    if not any(i is not None for n in names for i in det.ids.get(n, [])):
        return None
    return {n: det.ids.get(n, [None] * len(det.frames)) for n in names}


def summary(sol: RigSolution, det: Detections) -> dict[str, Any]:
    """The `--json` object: per camera intrinsics, RMS, views used / rejected; per pair R (Rodrigues), T, RMS."""
    cams = {}
    for name, cam in sol.cameras.items():
        rejected = [{"view": det.labels[name][k], "reason": r} for k, r in enumerate(sol.verdicts[name])
                    if r in REJECTED]
        cams[name] = {"fx": float(cam.K[0, 0]), "fy": float(cam.K[1, 1]), "cx": float(cam.K[0, 2]),
                      "cy": float(cam.K[1, 2]), "dist": [float(v) for v in cam.dist],
                      "rms": float(sol.rms_px[name]), "views_used": int(sol.views_used[name]),
                      "views_rejected": rejected, "std_px": std_px(sol.std.get(name, {})),
                      "dist_std": {k: float(v) for k, v in sol.std.get(name, {}).items() if k in DIST_TERMS}}
    pairs = {k: {"R": matrix_to_rodrigues(p.R).tolist(), "T": [float(v) for v in p.T], "rms": float(p.rms_px),
                 "baseline_std_mm": _finite(p.baseline_std_mm), "rotation_std_deg": _finite(p.rotation_std_deg)}
             for k, p in sol.pairs.items()}
    return {"cameras": cams, "pairs": pairs, "warnings": list(sol.warnings)}


DIST_TERMS = ("k1", "k2", "p1", "p2", "k3")


def std_px(std: dict[str, float]) -> dict[str, float]:
    """σ of fx, fy, cx, cy (px; 0 for a parameter held fixed)."""
    return {k: float(std.get(k, 0.0)) for k in ("fx", "fy", "cx", "cy")}


def _finite(v: float) -> float | None:
    """v, or None (JSON null) when it is not a number."""
    return float(v) if np.isfinite(v) else None


def calibrate_sources(ctx: JobContext, sources: list[Source], cols: int, rows: int, square_mm: float,
                      pairs: list[tuple[str, str]], *, options: CalibOptions | None = None, stride: int = 1,
                      max_views: int = 30, workers: int | None = None,
                      excluded: dict[str, list[int]] | None = None,
                      charuco: Charuco | None = None) -> tuple[RigSolution, Detections]:
    """Detect and solve (no saving): the standalone command's whole job."""
    if cols < 2 or rows < 2:
        raise InputError(f"board {cols}x{rows}: at least 2x2 inner corners are needed")
    det = detect_all(ctx.sub(0.0, 0.7), sources, cols, rows, stride=stride, workers=workers, charuco=charuco)
    check_found(sources, det, cols, rows, charuco)
    sol = solve(ctx.sub(0.7, 1.0), sources, det, cols, rows, square_mm, pairs, options=options,
                max_views=max_views, excluded=excluded)
    return sol, det


# -- the project form -----------------------------------------------------------------------------------

def project_sources(project) -> list[Source]:
    """Sources of a project's calibration footage (videos or image folders) on the rig's frame clock."""
    media = project.config.calibration_media
    if not media:
        raise InputError("the project has no calibration footage", path=project.root / "project.toml",
                         hint="add [calibration_media.<camera>] entries, or use the standalone form "
                         "`headpose calibrate --camera NAME=FILES ...`")
    offsets = {c: int(m.offset_frames) for c, m in media.items()}
    tcs = {c: m.start_timecode for c, m in media.items() if m.start_timecode}
    if not any(offsets.values()) and len(tcs) == len(media) and len(set(tcs.values())) > 1:
        from capture.sync import timecode_offsets

        offsets = timecode_offsets(tcs, project.config.rig.frame_rate, project.config.rig.drop_frame)
    out = []
    for cam in project.config.rig.camera_names():
        if cam not in media:
            continue
        path = project.resolve(media[cam].path)
        src = source_from_spec(cam, str(path))
        src.offset = offsets.get(cam, 0)
        out.append(src)
    return out


@dataclass
class Settings(StageSettings):
    """project.toml [stages.calibrate]: `excluded` is a per-camera table of common frames left out (the
    Calibration panel's journalled exclusions lie over it); the solver's options (geometry.calibrate.CalibOptions
    fields: dist_terms, fix_aspect, ...) go in `extra`; `reuse_detections` re-solves from the stored
    detections; `workers`: detection processes (None: all)."""

    TABLE: ClassVar[str] = "calibrate"
    stride: int = 1
    max_views: int = 50
    excluded: dict[str, list[int]] = field(default_factory=dict)
    workers: int | None = None
    reuse_detections: bool = False

    def options(self) -> CalibOptions:
        """The solver's options: CalibOptions fields found in `extra` (other keys ignored)."""
        return CalibOptions(**{k: self.extra[k] for k in asdict(CalibOptions()) if k in self.extra})


@dataclass
class Result(StageResult):
    """Per camera intrinsics, RMS, views used and rejected, σ; per pair R (Rodrigues), T, RMS; warnings.
    A Result that run() returned also holds `solution`: the (RigSolution, Detections) it saved (not recorded)."""

    cameras: dict[str, dict[str, Any]] = field(default_factory=dict)
    pairs: dict[str, dict[str, Any]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def rig(self, project) -> dict[str, Any]:
        """The stored solve the Calibration panel draws: cameras {name: Camera}, pairs {key: PairCalibration},
        stats {camera: {rms_px, views_used}}, std {camera: {param: σ}} and the warnings (empty when the store
        has none)."""
        from capture.calibration_store import camera_stats, load_cameras, load_pairs, load_uncertainty

        try:
            std, warnings = load_uncertainty(project.store)
            return {"cameras": load_cameras(project.store), "pairs": load_pairs(project.store),
                    "stats": camera_stats(project.store), "std": std, "warnings": warnings}
        except InputError:
            return {"cameras": {}, "pairs": {}, "stats": {}, "std": {}, "warnings": []}

    def views(self, project, camera: str):
        """The stored per-view record of one camera (capture.calibration_store.ViewRecord), None when absent."""
        return stored_views(project, camera)

    def coverage(self, project, camera: str, cell_px: int = 16) -> np.ndarray | None:
        """Where the used views' board corners fell in the image: a (width / cell) x (height / cell) histogram
        of counts, None without a stored record."""
        v = self.views(project, camera)
        if v is None:
            return None
        size = _image_size(project, camera)
        w, h = size if size else (int(np.nanmax(v.corners[..., 0]) + 1), int(np.nanmax(v.corners[..., 1]) + 1))
        pts = v.corners[np.asarray(v.used, bool)].reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        hist, _, _ = np.histogram2d(pts[:, 0], pts[:, 1], bins=[max(1, w // cell_px), max(1, h // cell_px)],
                                    range=[[0, w], [0, h]])
        return hist


def stored_views(project, camera: str):
    """A camera's stored per-view record (None when absent)."""
    from capture.calibration_store import load_views

    try:
        return load_views(project.store, camera)
    except (InputError, AttributeError):
        return None


def excluded_views(project, camera: str) -> set[int]:
    """Common frames of a camera left out of the solve: the journalled exclusions over project.toml's list."""
    from capture.edits import calibration_excluded

    return set(calibration_excluded(project.store, Settings.for_project(project).excluded).get(camera, []))


def set_excluded(project, camera: str, frames: list[int]) -> None:
    """Journal a camera's excluded views (on disk before anything shows them) and apply them to the store."""
    project.journal.append("set_calibration_excluded", camera=camera, frames=sorted(int(f) for f in frames))
    project.checkpoint()


def _image_size(project, camera: str) -> tuple[int, int] | None:
    """(width, height) px of a calibrated camera."""
    from capture.calibration_store import load_cameras

    try:
        cam = load_cameras(project.store).get(camera)
    except InputError:
        return None
    return (int(cam.width), int(cam.height)) if cam is not None else None


def run(ctx: JobContext, project, settings: Settings | None = None) -> Result:
    """The stage contract: detect the board in the project's calibration footage (or reuse the stored
    detections), solve the rig, save cameras, pairs and per-view verdicts to the store, and the record."""
    from capture.edits import calibration_excluded

    st = settings if settings is not None else Settings.for_project(project)
    board = project.config.board
    cols, rows, sq = board.inner_cols, board.inner_rows, board.square_mm
    charuco = charuco_spec(board)
    options = st.options()
    # views left out: the journalled lists (the Calibration panel's) over the settings' / project.toml's
    excluded = calibration_excluded(project.store, st.excluded)
    sources = project_sources(project)
    names = {s.name for s in sources}
    pairs = [tuple(p) for p in project.config.rig.pairs if p[0] in names and p[1] in names]
    det = load_detections(project, sources) if st.reuse_detections else None
    if det is None:
        det = detect_all(ctx.sub(0.0, 0.7), sources, cols, rows, stride=st.stride, workers=st.workers,
                         charuco=charuco)
        check_found(sources, det, cols, rows, charuco)
    sol = solve(ctx.sub(0.7, 0.97), sources, det, cols, rows, sq, pairs, options=options,
                max_views=st.max_views, excluded=excluded)
    save(project, sol, det, {"board": [cols, rows, sq], "stride": st.stride, "max_views": st.max_views,
                             "options": asdict(options), "excluded": excluded,
                             "footage": {s.name: project.relative(s.where()) for s in sources}})
    result = save_record(project, "calibrate", Result(**summary(sol, det)))
    result.solution = (sol, det)
    ctx.report(1.0, "calibration saved")
    return result


def load(project) -> Result | None:
    """What the last calibration solved (None when the project was never calibrated from footage, or the
    store lost it)."""
    return read_record(project, "calibrate", Result)


def charuco_spec(board) -> Charuco | None:
    """The ChArUco spec of a project's board (project.toml board.type = "charuco"), None for a chequerboard."""
    if getattr(board, "type", "chessboard") != "charuco":
        return None
    return Charuco(board.inner_cols, board.inner_rows, board.square_mm, board.marker_mm, board.dictionary)


def save(project, sol: RigSolution, det: Detections, provenance: dict[str, Any]) -> str:
    """Write a solution and its per-view records into the project's store; returns the calibration id."""
    from capture.calibration_store import PairCalibration, ViewRecord, save_cameras

    n_pts = project.config.board.inner_cols * project.config.board.inner_rows
    views = {}
    for cam in sol.cameras:
        corners = np.full((len(det.frames), n_pts, 2), np.nan, np.float32)
        for k, (c, ids) in enumerate(zip(det.corners[cam], det.ids.get(cam, [None] * len(det.frames)))):
            if c is not None:
                corners[k][slice(None) if ids is None else ids] = c
        verdict = sol.verdicts[cam]
        views[cam] = ViewRecord(det.labels[cam], corners, np.array([v is None for v in verdict]),
                                ["" if v is None else v for v in verdict], sol.view_rms_px[cam],
                                np.array(det.sharpness[cam], float), np.array(det.frames),
                                ["" if v is None else v for v in det.reasons[cam]])
    pairs = {k: PairCalibration(p.a, p.b, p.R, p.T, p.E, p.F, p.rms_px, p.baseline_std_mm, p.rotation_std_deg)
             for k, p in sol.pairs.items()}
    provenance = {**provenance, "references": sol.references}
    with project.store.transaction() as f:
        return save_cameras(f, sol.cameras, pairs, rms_px=sol.rms_px, views_used=sol.views_used, views=views,
                            provenance=provenance, std=sol.std, warnings=sol.warnings)


def info_section(project) -> dict[str, Any] | None:
    """`headpose info`'s calibration section: per camera σ of fx fy cx cy, per pair σ of the baseline and
    rotation, and the solve's warnings; None when the project was never calibrated."""
    from capture.calibration_store import current_id, load_pairs, load_uncertainty

    if current_id(project.store) is None:
        return None
    std, warnings = load_uncertainty(project.store)
    pairs = {k: {"baseline_mm": float(np.linalg.norm(p.T)), "baseline_std_mm": _finite(p.baseline_std_mm),
                 "rotation_std_deg": _finite(p.rotation_std_deg)} for k, p in load_pairs(project.store).items()}
    cams = {n: {"std_px": std_px(s), "dist_std": {k: v for k, v in s.items() if k in DIST_TERMS}}
            for n, s in std.items()}
    return {"cameras": cams, "pairs": pairs, "warnings": warnings}


def load_detections(project, sources: list[Source]) -> Detections | None:
    """Detections saved by the last calibration (for a re-solve after excluding views), or None."""
    from capture.calibration_store import load_views

    try:
        recs = {s.name: load_views(project.store, s.name) for s in sources}
    except InputError:
        return None
    if any(r is None or not len(r.frames) for r in recs.values()):
        return None
    frames = [int(f) for f in next(iter(recs.values())).frames]
    if any([int(f) for f in r.frames] != frames for r in recs.values()):
        return None
    det = Detections(frames, {}, {}, {}, {})
    for name, r in recs.items():
        seen = [~np.isnan(c).any(axis=1) for c in r.corners]
        det.corners[name] = [c[m].astype(np.float32) if m.any() and (m.all() or charuco_spec(project.config.board))
                             else None for c, m in zip(r.corners, seen)]
        det.ids[name] = [None if m.all() or not m.any() else np.nonzero(m)[0] for m in seen]
        det.sharpness[name] = [float(v) for v in r.sharpness_px]
        det.reasons[name] = [v or None for v in r.detect_reasons]
        det.labels[name] = list(r.names)
    return det
