"""The main job: generate the synthetic demo project, then run every demo step in pipeline order, scoring each.

Each step module `app/demo/scoring/<score key>.py` listed in DEMO_STAGES defines
`demo_step(project, ctx, state) -> dict[str, float] | None`; the returned dict becomes `scores[<score key>]`.
`state` carries things later steps need (corpus path, run dirs, ...). Modules not yet written are skipped.
"""

from __future__ import annotations

import importlib
import shutil
import time
from pathlib import Path
from typing import Any

from app.jobs.base import JobContext
from app.jobs.stage import plain

# (module, score key), in pipeline order.
DEMO_STAGES: list[tuple[str, str]] = [
    ("app.demo.scoring.ingest", "ingest"),
    ("app.demo.scoring.calibration", "calibration"),
    ("app.demo.scoring.tracking", "tracking"),
    ("app.demo.scoring.reconstruction", "reconstruction"),
    ("app.demo.scoring.corpus", "corpus"),
    ("app.demo.scoring.learning", "learning"),
    ("app.demo.scoring.review", "review"),
]


def available_steps() -> list[tuple[str, str, Any]]:
    """The demo steps whose modules exist, as (module, score key, function)."""
    steps = []
    for mod_name, key in DEMO_STAGES:
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as e:
            if e.name == mod_name:
                continue
            raise
        fn = getattr(mod, "demo_step", None)
        if fn is not None:
            steps.append((mod_name, key, fn))
    return steps


def run_demo(ctx: JobContext, out: str | Path, *, size: str = "demo", seed: int = 0,
             motion: str | Path | None = None, stages: list[str] | None = None) -> dict[str, Any]:
    """Generate the demo project under `out` and run the pipeline; returns {"project", "scores", ...}."""
    from capture.lock import project_lock
    from capture.synthetic import generate

    out = Path(out)
    _refuse_foreign(out)
    out.mkdir(parents=True, exist_ok=True)
    with project_lock(out, "headpose demo"):  # another process writing it: wait, then refuse
        _clear_previous_demo(out)
        (out / DEMO_MARK).write_text("made by `headpose demo`: it replaces this folder when run again\n")
        return _demo(ctx, out, generate, size, seed, motion, stages)


def _demo(ctx: JobContext, out: Path, generate: Any, size: str, seed: int, motion: str | Path | None,
          stages: list[str] | None) -> dict[str, Any]:
    """Generate and run the demo in `out` (cleared and marked, its lock held)."""
    steps = [s for s in available_steps() if stages is None or s[1] in stages]
    bounds = progress_bounds(size, [key for _, key, _ in steps])
    t0 = time.monotonic()
    project = generate(out, size=size, seed=seed, motion=motion, ctx=ctx.sub(*bounds["generate"]))
    scores: dict[str, dict[str, float]] = {}
    state: dict[str, Any] = {"size": size, "seed": seed}
    seconds: dict[str, float] = {"generate": round(time.monotonic() - t0, 2)}
    for _, key, fn in steps:
        t0 = time.monotonic()
        sub = ctx.sub(*bounds[key])
        sub.report(0.0, f"{key}")
        result = fn(project, sub, state)
        seconds[key] = round(time.monotonic() - t0, 2)
        if result:
            scores[key] = plain(result)
        ctx.event(stage=key, scores=scores.get(key))
    from app.demo.verdict import UTTERANCE_DEFINITION, dedupe, verdict

    scores = dedupe(scores)   # the stages' keys once each; --motion's scores measure another thing, kept whole
    if motion is not None:
        scores["motion"] = plain(motion_scores(project, motion, state))
    ctx.report(1.0, "demo done")
    return {"project": str(project.root.resolve()), "scores": scores, "verdict": verdict(scores),
            "seconds": seconds,
            "utterances": UTTERANCE_DEFINITION, "run_verdicts": state.get("verdicts", {}),
            **{k: v for k, v in state.items() if k in ("report",)}}


# Seconds each part of the demo took on this project's 2-core development machine, idle (see README): the
# progress bar gives each part its share of the whole, so the ETA (elapsed time over fraction done) holds steady
# instead of jumping as a short step follows a long one. A size missing here weighs the parts equally.
STEP_SECONDS: dict[str, dict[str, float]] = {
    "tiny": {"generate": 3.9, "ingest": 0.1, "calibration": 21.6, "tracking": 10.6, "reconstruction": 1.0,
             "corpus": 0.2, "learning": 1.4, "review": 0.01},
    "demo": {"generate": 97, "ingest": 0.9, "calibration": 75, "tracking": 34, "reconstruction": 6.4, "corpus": 1.1,
             "learning": 39, "review": 6.6},
}


def progress_bounds(size: str, keys: list[str]) -> dict[str, tuple[float, float]]:
    """(start, end) of the progress fraction for "generate" and each step key, in proportion to the measured
    seconds of `size` (equal shares where it has none)."""
    table = STEP_SECONDS.get(size, {})
    parts = ["generate", *keys]
    weights = [float(table.get(k, 0.0)) for k in parts]
    if not all(w > 0 for w in weights):
        weights = [1.0] * len(parts)
    total = sum(weights)
    out, lo = {}, 0.0
    for k, w in zip(parts, weights, strict=True):
        out[k] = (lo, lo + w / total)
        lo += w / total
    return out


def motion_scores(project, motion: str | Path, state: dict[str, Any]) -> dict[str, Any]:
    """demo --motion: subject A's recovered pose against the file's own (per axis, deg), the markup the
    stages used, and the point count of an exported stream and of the reconstructed shapes."""
    import numpy as np

    from app.jobs.export import export_landmarks
    from capture.synthetic.external import NAME, load_motion
    from tracking.markup import markup_for

    n = int(load_motion(motion)["shapes"].shape[1])
    out: dict[str, Any] = {"points": n, "markup": markup_for(project, n).name}
    cams = [c for c in project.config.rig.camera_names("A") if project.store.exists(f"takes/{NAME}/{c}/landmarks")]
    if cams:
        exported = export_landmarks(project, NAME, cams[0], str(project.root / "exports" / f"{NAME}_{cams[0]}.npz"),
                                    force=True)
        out["export_points"] = exported["points"]
    shape = project.store.array(f"takes/{NAME}/A/shape3d")
    if shape is not None:
        out["shape3d_points"] = int(np.asarray(shape).shape[1])
    if "reconstruction_scoring" in state:
        from app.demo.scoring.reconstruction import score

        results, gt, seats = state["reconstruction_scoring"]
        if results and "A" in results:
            sc = score({"A": results["A"]}, gt, seats)
            out.update({k: v for k, v in sc.items() if k.startswith("pose_err_deg")})
    return out


DEMO_MARK = ".headpose-demo"  # the mark of a folder `headpose demo` made (the only kind it replaces)


def _refuse_foreign(out: Path) -> None:
    """Refuse an --out that is a file, or a non-empty folder that `headpose demo` did not make (no mark)."""
    from geometry.errors import InputError

    if out.exists() and not out.is_dir():
        raise InputError("--out is a file, not a folder", path=out, hint="choose another --out folder")
    if out.is_dir() and not (out / DEMO_MARK).is_file() and any(p.name != ".lock" for p in out.iterdir()):
        raise InputError("the folder exists and was not made by `headpose demo`; nothing was changed", path=out,
                         hint="choose another --out folder; only folders the demo made (and marked) are replaced")


def _clear_previous_demo(out: Path) -> None:
    """Empty an earlier demo folder at `out` (marked as the demo's own; its lock file stays, held by us)."""
    _refuse_foreign(out)
    for p in out.iterdir():
        if p.name == ".lock":
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


