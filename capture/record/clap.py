"""A clap (or clapperboard, or flash) found in a take's first seconds, as a check on the capture clock's sync.

Audio: the steepest rise of the 5 ms energy envelope, counted when it stands far above the signal's usual
level. Video: the largest jump of a frame's mean brightness from the frame before (a flash, a board
closing), counted when it stands far above the usual frame-to-frame change. Both give a time on the
stream's own clock; the take puts them on the take clock and compares them (take.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HEAD_S = 20.0      # a clap is looked for in the first seconds only
PROMINENCE = 8.0   # how far above the usual the event must stand


def audio_clap_s(path: Path, head_s: float = HEAD_S) -> float | None:
    """Seconds into the WAV of its clap (the steepest energy rise), None when there is none."""
    import soundfile as sf

    info = sf.info(str(path))
    x, rate = sf.read(str(path), frames=int(head_s * info.samplerate), dtype="float32", always_2d=True)
    x = x.mean(axis=1)
    win = max(1, int(0.005 * rate))
    n = x.size // win
    if n < 4:
        return None
    energy = np.sqrt((x[:n * win].reshape(n, win) ** 2).mean(axis=1))
    rise = np.diff(energy)
    k = int(np.argmax(rise))
    if rise[k] < 0.05 or rise[k] < PROMINENCE * (np.median(np.abs(rise)) + 1e-4):
        return None
    return (k + 1) * win / rate


def video_clap_frame(path: Path, fps: float, head_s: float = HEAD_S) -> int | None:
    """Index of the frame where the clap shows (the largest brightness jump), None when there is none."""
    import av

    means = []
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        s.thread_type = "AUTO"
        for fr in c.decode(s):
            means.append(float(fr.to_ndarray(format="gray").mean()) if fr.width <= 320 else
                         float(fr.reformat(width=80, height=60, format="gray").to_ndarray().mean()))
            if len(means) >= head_s * fps:
                break
    d = np.abs(np.diff(np.asarray(means)))
    if d.size < 3:
        return None
    k = int(np.argmax(d))
    if d[k] < 20 or d[k] < PROMINENCE * (np.median(d) + 0.5):
        return None
    return k + 1
