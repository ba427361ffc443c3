"""Optional zero-phase low-pass filtering of trajectories (3D points or pose) along time; off by default.

A Butterworth filter is run forwards and backwards (scipy.signal.sosfiltfilt), so features do not shift in
time. NaN gaps split the signal into runs that are filtered separately; gaps stay NaN and runs too short to
filter are left unchanged.
"""

from __future__ import annotations

import numpy as np

from geometry.errors import InputError


def lowpass(x: np.ndarray, cutoff_hz: float, fps: float, order: int = 4) -> np.ndarray:
    """Zero-phase low-pass of x (T, ...) along axis 0 at cutoff_hz for a signal sampled at fps."""
    x = np.asarray(x, float)
    nyq = fps / 2
    if not 0 < cutoff_hz < nyq:
        raise InputError(f"smoothing cut-off {cutoff_hz} Hz must be between 0 and {nyq:.2f} Hz "
                         "(half the frame rate)")
    from scipy.signal import butter, sosfiltfilt  # imported here: scipy.signal takes seconds to import

    sos = butter(order, cutoff_hz / nyq, output="sos")
    out = x.copy()
    flat = out.reshape(x.shape[0], -1)
    src = x.reshape(x.shape[0], -1)
    need = 3 * (2 * len(sos) + 1)
    full = np.isfinite(src).all(0)
    if full.any() and x.shape[0] > need:  # complete columns: one vectorised call
        flat[:, full] = sosfiltfilt(sos, src[:, full], axis=0)
    for col in np.nonzero(~full)[0]:
        for lo, hi in true_runs(np.isfinite(src[:, col])):
            if hi - lo > need:
                flat[lo:hi, col] = sosfiltfilt(sos, src[lo:hi, col])
    return out


def true_runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True in a boolean vector."""
    d = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist(), strict=True))
