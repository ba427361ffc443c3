"""The ±1 sigma band of a monocular head pose, drawn under the rotation curves of a pyqtgraph plot.

Reads /takes/<take>/<subject>/pose_sigma (written by the monocular fit, app/jobs/reconstruct_mono) and shades,
per axis, pose - sigma .. pose + sigma in the axis' colour; frames without a sigma (stereo frames) are not
shaded. A caption says how many frames are monocular and their mean sigma.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg


class PoseSigmaBands:
    """One translucent band per rotation axis on `plot`, coloured like its curve."""

    def __init__(self, plot: pg.PlotItem, colours: tuple[tuple[int, int, int], ...]) -> None:
        self.plot = plot
        self.lo = [plot.plot(pen=None) for _ in colours]
        self.hi = [plot.plot(pen=None) for _ in colours]
        self.fills = []
        for lo, hi, c in zip(self.lo, self.hi, colours, strict=True):
            fill = pg.FillBetweenItem(lo, hi, brush=pg.mkBrush(*c, 60))
            fill.setZValue(-10)
            plot.addItem(fill)
            self.fills.append(fill)
        self.caption = ""
        self.monocular_frames = 0

    def clear(self) -> None:
        """No band."""
        for c in (*self.lo, *self.hi):
            c.setData([], [])
        self.caption, self.monocular_frames = "", 0

    def update(self, t: np.ndarray, angles_deg: np.ndarray, sigma_deg: np.ndarray | None) -> None:
        """Bands of angles (T, 3) +- sigma (T, >= 3); NaN sigma leaves a frame unshaded."""
        if sigma_deg is None or not np.isfinite(sigma_deg).any():
            self.clear()
            return
        s = np.asarray(sigma_deg, float)[: len(angles_deg), :3]
        a = np.asarray(angles_deg, float)[: len(s)]
        tt = np.asarray(t, float)[: len(s)]
        for i in range(3):
            self.lo[i].setData(tt, a[:, i] - s[:, i], connect="finite")
            self.hi[i].setData(tt, a[:, i] + s[:, i], connect="finite")
        mono = np.isfinite(s).all(1)
        self.monocular_frames = int(mono.sum())
        mean = s[mono].mean(0)
        self.caption = (f"monocular pose on {self.monocular_frames}/{len(s)} frames, band ±1σ "
                        f"(mean σ nod {mean[0]:.2f}°, yaw {mean[1]:.2f}°, roll {mean[2]:.2f}°)")
