"""Read truth/prediction sequence files (.npz) for `headpose evaluate --truth --pred`.

A file holds `rotation` (frames × 3, deg) and optionally `translation` (frames × 3, mm), `shapes`
(frames × M × 3, mm), `audio` (16 kHz mono; `audio_rate_hz` to say otherwise), `samples` (N × frames × 3
or 6). Several utterances in one file are stacked either with a per-frame `index` (one label per frame)
or as (utterances × frames × 3) arrays padded with NaN; `uids` may name them.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from geometry.errors import InputError


def _load(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an .npz file (no pickles)."""
    if not path.is_file():
        raise InputError("sequence file not found", path=str(path), hint="give an .npz with a 'rotation' array")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError) as e:
        raise InputError(f"not a readable .npz ({e})", path=str(path),
                         hint="save with numpy.savez(path, rotation=..., translation=...)") from e
    for key in ("rotation", "translation", "shapes", "samples", "audio"):
        if key in arrays and arrays[key].dtype.kind not in "iuf":
            raise InputError(f"'{key}' holds {arrays[key].dtype} values, not real numbers", path=str(path),
                             hint=f"save '{key}' as a float array (degrees, mm or samples)")
    return arrays


def _pose(d: dict[str, np.ndarray], sl, path: Path) -> np.ndarray:
    """rotation (+ translation) of one utterance as frames × 3|6."""
    rot = np.asarray(d["rotation"][sl], float)
    if rot.ndim != 2 or rot.shape[1] != 3:
        raise InputError(f"'rotation' must be frames × 3 (nod, yaw, roll deg), got {rot.shape}", path=str(path))
    if "translation" in d:
        tr = np.asarray(d["translation"][sl], float)
        if tr.shape != rot.shape:
            raise InputError(f"'translation' {tr.shape} does not match 'rotation' {rot.shape}", path=str(path))
        rot = np.concatenate([rot, tr], axis=1)
    keep = np.all(np.isfinite(rot), axis=1)
    return rot[keep]


def _inner_nan_frames(d: dict[str, np.ndarray], sl) -> int:
    """Non-finite rotation frames that are not trailing padding (a stacked file pads short utterances with NaN)."""
    bad = ~np.all(np.isfinite(np.asarray(d["rotation"][sl], float).reshape(-1, 3)), axis=1)
    last_good = np.flatnonzero(~bad)
    return int(bad[: last_good[-1] + 1].sum()) if len(last_good) else int(bad.sum())


def read_sequences(path: str | Path) -> list[dict]:
    """Utterances in one .npz: dicts uid, pose (frames × 3|6), audio, audio_rate_hz, samples, shapes."""
    path = Path(path)
    d = _load(path)
    if "rotation" not in d:
        raise InputError(f"no 'rotation' array (found {sorted(d)})", path=str(path),
                         hint="name the frames × 3 nod/yaw/roll array 'rotation'")
    rate = float(d["audio_rate_hz"]) if "audio_rate_hz" in d else 16000.0
    rot = d["rotation"]
    if "index" in d:
        idx = d["index"]
        if len(idx) != len(rot):
            raise InputError(f"'index' has {len(idx)} entries for {len(rot)} frames", path=str(path))
        labels = list(dict.fromkeys(idx.tolist()))
        return [{"uid": str(lab), "pose": _pose(d, np.asarray(idx) == lab, path), "audio": None,
                 "audio_rate_hz": rate, "samples": None, "path": str(path),
                 "nan_frames": _inner_nan_frames(d, np.asarray(idx) == lab)} for lab in labels]
    if rot.ndim == 3:
        uids = [str(u) for u in d["uids"]] if "uids" in d else [f"{path.stem}-{i}" for i in range(len(rot))]
        return [{"uid": uids[i], "pose": _pose(d, i, path), "audio": None, "audio_rate_hz": rate,
                 "samples": None, "path": str(path), "nan_frames": _inner_nan_frames(d, i)} for i in range(len(rot))]
    uid = str(d["uids"][0]) if "uids" in d else path.stem
    return [{"uid": uid, "pose": _pose(d, slice(None), path),
             "audio": np.asarray(d["audio"], float).reshape(-1) if "audio" in d else None,
             "audio_rate_hz": rate, "samples": np.asarray(d["samples"], float) if "samples" in d else None,
             "shapes": np.asarray(d["shapes"], float) if "shapes" in d else None, "path": str(path),
             "nan_frames": _inner_nan_frames(d, slice(None))}]


def read_many(paths: list[str | Path]) -> list[dict]:
    """Utterances of several files, in order."""
    out = []
    for p in paths:
        out.extend(read_sequences(p))
    return out


def stated_rates(paths: list[str | Path]) -> dict[str, Fraction]:
    """The frame rate each file states in its `fps` array ('25', '60000/1001', 59.94 ...), for files that do."""
    from capture.rates import parse_rate

    out = {}
    for p in paths:
        d = _load(Path(p))
        if "fps" in d:
            v = d["fps"].item() if d["fps"].size == 1 else d["fps"]
            try:
                out[str(p)] = parse_rate(v.decode() if isinstance(v, bytes) else v)
            except InputError as e:
                raise InputError(f"its 'fps': {e}", path=str(p)) from None
    return out
