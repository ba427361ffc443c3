"""Speech features at the motion rate: framing on an exact video clock (59.94 by default, any rate of
capture/rates.py through `at_rate`), power spectrum, mel filterbank, LogfBank, MFCC (all coefficients),
RMS energy and deltas, vectorised over frames.

Alignment rule (clock "exact"): feature frame k belongs to video frame k, which is shown during
[k/fps, (k+1)/fps). The analysis window (2 video frames long, 534 samples at 16 kHz) is centred on the
middle of that interval, (k + 0.5)/fps, so it spans [(k - 0.5)/fps, (k + 1.5)/fps). Window starts are
rounded from the exact rational clock fps = 60000/1001 for every frame separately, so they never drift.
Audio before 0 and after the end is zero-padded. The default frame count is the number of video frames
that start inside the audio, ceil(duration * fps); pass `n_frames` to match a take's video exactly.

Clock "psf" reproduces python_speech_features' framing instead (frame k starts at sample k * 267, frame
count 1 + ceil((N - 534) / 267)), which the `greenwood2018` preset needs to match the published front end;
its integer hop drifts by about 0.9 frames per minute against the video.

The two presets: `thesis` = Hamming window, HTK triangles, exact centred clock, no normalisation;
`greenwood2018` = the thesis author's released code, bit for bit in its choices:
`sig = sig.astype(np.float32) / sig.max()` (the SIGNED maximum) then python_speech_features'
`logfbank(sig, 16000, winlen=2/59.94, winstep=1/59.94, nfilt=40, nfft=1024, preemph=0.97)` (its own
framing and frame count, float32 pre-emphasis, rectangular window, integer-bin triangles).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, replace
from fractions import Fraction

import numpy as np
import scipy.fft
import scipy.signal

from capture.rates import THESIS_FPS
from geometry.errors import InputError

FPS = THESIS_FPS  # the thesis rate (NTSC, exact): the default clock
SAMPLE_RATE_HZ = 16000
EPS = np.finfo(np.float64).eps


@dataclass(frozen=True)
class FeatureConfig:
    """Front-end settings; the presets below are the two that matter."""

    sample_rate_hz: int = SAMPLE_RATE_HZ
    fps: Fraction = FPS
    window_frames: float = 2.0  # analysis window length in video frames (2/59.94 s)
    window: str = "hamming"  # "hamming" | "rect"
    nfft: int = 1024
    nfilt: int = 40
    low_hz: float = 0.0
    high_hz: float | None = None  # None = Nyquist
    preemph: float = 0.0
    peak: str = "none"  # "none" | "signed_max": divide the float32 signal by its signed maximum first
    filterbank: str = "htk"  # "htk" (continuous triangles in Hz) | "psf" (integer FFT-bin triangles)
    clock: str = "exact"  # "exact" (59.94 rational clock, centred) | "psf" (integer hop from 0)

    @property
    def window_samples(self) -> int:
        """Analysis window length in samples (534 at 16 kHz)."""
        return _round_half_up(Fraction(self.window_frames) * self.sample_rate_hz / self.fps)

    @property
    def hop_samples_exact(self) -> Fraction:
        """The exact hop (one video frame) in samples, e.g. 266.93 at 16 kHz."""
        return Fraction(self.sample_rate_hz) / self.fps

    def to_dict(self) -> dict:
        """JSON-ready settings for provenance."""
        d = asdict(self)
        d["fps"] = f"{self.fps.numerator}/{self.fps.denominator}"
        return d


PRESETS: dict[str, FeatureConfig] = {
    # Hamming window, |DFT|^2, 40 HTK mel triangles, exact motion clock.
    "thesis": FeatureConfig(),
    # python_speech_features.logfbank(nfilt=40, nfft=1024, preemph=0.97, rectangular window,
    # winlen=2/59.94, winstep=1/59.94) on sig.astype(float32) / sig.max() (signed maximum).
    "greenwood2018": FeatureConfig(window="rect", preemph=0.97, peak="signed_max", filterbank="psf",
                                   clock="psf"),
}


def at_rate(cfg: FeatureConfig, fps: Fraction) -> FeatureConfig:
    """The same front end on another video clock: window 2 frames, hop 1 frame of `fps`.

    The FFT grows to the next power of two when the window outgrows it (below ~31 fps at 16 kHz), so no
    sample of the window is cut off.
    """
    out = replace(cfg, fps=Fraction(fps))
    nfft = max(cfg.nfft, 1 << (out.window_samples - 1).bit_length())
    return replace(out, nfft=nfft)


def preset(name: str) -> FeatureConfig:
    """A named preset (InputError listing the choices otherwise)."""
    if name not in PRESETS:
        raise InputError(f"unknown feature preset '{name}'", hint=f"choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


def _round_half_up(x: Fraction | float) -> int:
    """Round to the nearest integer, halves up (as python_speech_features does)."""
    return int(math.floor(Fraction(x) + Fraction(1, 2)))


def video_frame_count(n_samples: int, cfg: FeatureConfig = PRESETS["thesis"]) -> int:
    """Video frames that start inside `n_samples` of audio: ceil(n * fps / rate)."""
    num = n_samples * cfg.fps.numerator
    den = cfg.sample_rate_hz * cfg.fps.denominator
    return -(-num // den)


def frame_starts(n_samples: int, cfg: FeatureConfig, n_frames: int | None = None) -> np.ndarray:
    """First sample of every analysis window (may be negative or past the end: zero-padded)."""
    L = cfg.window_samples
    if cfg.clock == "psf":
        step = _round_half_up(cfg.hop_samples_exact)
        if n_frames is None:
            n_frames = 1 if n_samples <= L else 1 + int(math.ceil((n_samples - L) / step))
        return np.arange(n_frames, dtype=np.int64) * step
    if n_frames is None:
        n_frames = video_frame_count(n_samples, cfg)
    # centre (k + 0.5) hops, start = centre - L/2, each rounded from the exact rational clock
    k = np.arange(n_frames, dtype=np.int64)
    num = (2 * k + 1) * cfg.sample_rate_hz * cfg.fps.denominator - L * cfg.fps.numerator
    den = 2 * cfg.fps.numerator
    return (2 * num + den) // (2 * den)


def frame_signal(x: np.ndarray, cfg: FeatureConfig, n_frames: int | None = None) -> np.ndarray:
    """Frames × window_samples view of the zero-padded signal (a copy only of the padding)."""
    x = np.asarray(x, dtype=np.float64)
    starts = frame_starts(len(x), cfg, n_frames)
    L = cfg.window_samples
    if len(starts) == 0:
        return np.zeros((0, L))
    lo = int(min(0, starts[0]))
    hi = int(max(len(x), starts[-1] + L))
    padded = np.zeros(hi - lo)
    padded[-lo:-lo + len(x)] = x
    windows = np.lib.stride_tricks.sliding_window_view(padded, L)
    return windows[starts - lo]


def prepare_signal(x: np.ndarray, cfg: FeatureConfig) -> np.ndarray:
    """Peak normalisation and pre-emphasis over the whole signal, as configured.

    "signed_max" follows the published code exactly: float32 samples over their (signed) maximum, then
    python_speech_features' pre-emphasis, which stays in float32 for a float32 signal.
    """
    if cfg.peak == "signed_max":
        x = np.asarray(x).astype(np.float32)
        peak = x.max() if len(x) else np.float32(0)
        if not peak > 0:
            raise InputError("the signal has no positive sample, so it cannot be divided by its maximum",
                             hint="use the 'thesis' preset for this audio")
        x = x / peak
        return pre_emphasis(x, cfg.preemph).astype(np.float64)
    if cfg.peak != "none":
        raise InputError(f"unknown peak normalisation '{cfg.peak}'", hint="use 'none' or 'signed_max'")
    return pre_emphasis(np.asarray(x, dtype=np.float64), cfg.preemph)


def pre_emphasis(x: np.ndarray, coeff: float) -> np.ndarray:
    """y[0] = x[0], y[n] = x[n] - coeff x[n-1] (scipy's FIR filter, in the signal's own precision)."""
    if not coeff or len(x) == 0:
        return x
    return scipy.signal.lfilter(np.array([1.0, -coeff], x.dtype), np.array([1.0], x.dtype), x)


def window_function(cfg: FeatureConfig) -> np.ndarray:
    """The analysis window (symmetric Hamming as numpy defines it, or rectangular)."""
    if cfg.window == "hamming":
        return np.hamming(cfg.window_samples)
    if cfg.window == "rect":
        return np.ones(cfg.window_samples)
    raise InputError(f"unknown window '{cfg.window}'", hint="use 'hamming' or 'rect'")


def power_spectrum(frames: np.ndarray, cfg: FeatureConfig) -> np.ndarray:
    """Periodogram |DFT|^2 / nfft of windowed frames (frames × nfft/2+1, float32)."""
    if cfg.window_samples > cfg.nfft:
        raise InputError(f"nfft {cfg.nfft} is shorter than the {cfg.window_samples}-sample window",
                         hint="use nfft >= 1024 at 16 kHz")
    # float32 FFT: ~1.5x faster, and log-energies stay within 1e-5 of a float64 computation
    spec = scipy.fft.rfft((frames * window_function(cfg)).astype(np.float32), cfg.nfft, axis=-1)
    p = spec.view(np.float32)
    p = p * p
    return (p[:, 0::2] + p[:, 1::2]) * np.float32(1.0 / cfg.nfft)


def hz_to_mel(f_hz: np.ndarray | float) -> np.ndarray:
    """HTK mel scale: 2595 log10(1 + f/700)."""
    return 2595.0 * np.log10(1.0 + np.asarray(f_hz, dtype=np.float64) / 700.0)


def mel_to_hz(mel: np.ndarray | float) -> np.ndarray:
    """Inverse of hz_to_mel."""
    return 700.0 * (10.0 ** (np.asarray(mel, dtype=np.float64) / 2595.0) - 1.0)


@functools.lru_cache(maxsize=32)
def _filterbank_t32(cfg: FeatureConfig) -> np.ndarray:
    """The filterbank transposed, float32, built once per configuration (it is reused for every file)."""
    fb = mel_filterbank(cfg).T.astype(np.float32)
    fb.flags.writeable = False
    return fb


def mel_filterbank(cfg: FeatureConfig) -> np.ndarray:
    """nfilt × (nfft/2+1) triangular filters equally spaced on the mel scale (unit peak)."""
    high = cfg.high_hz if cfg.high_hz is not None else cfg.sample_rate_hz / 2
    mels = np.linspace(hz_to_mel(cfg.low_hz), hz_to_mel(high), cfg.nfilt + 2)
    n_bins = cfg.nfft // 2 + 1
    if cfg.filterbank == "psf":
        bins = np.floor((cfg.nfft + 1) * mel_to_hz(mels) / cfg.sample_rate_hz).astype(int)
        fb = np.zeros((cfg.nfilt, n_bins))
        for j in range(cfg.nfilt):
            a, b, c = bins[j], bins[j + 1], bins[j + 2]
            i = np.arange(a, b)
            fb[j, i] = (i - a) / (b - a)
            i = np.arange(b, c)
            fb[j, i] = (c - i) / (c - b)
        return fb
    if cfg.filterbank != "htk":
        raise InputError(f"unknown filterbank '{cfg.filterbank}'", hint="use 'htk' or 'psf'")
    edges = mel_to_hz(mels)
    f = np.arange(n_bins) * cfg.sample_rate_hz / cfg.nfft
    lower = (f[None, :] - edges[:-2, None]) / (edges[1:-1, None] - edges[:-2, None])
    upper = (edges[2:, None] - f[None, :]) / (edges[2:, None] - edges[1:-1, None])
    return np.maximum(0.0, np.minimum(lower, upper))


def fbank(x: np.ndarray, cfg: FeatureConfig = PRESETS["thesis"], n_frames: int | None = None) -> np.ndarray:
    """Mel filterbank energies (frames × nfilt)."""
    frames = frame_signal(prepare_signal(x, cfg), cfg, n_frames)
    return (power_spectrum(frames, cfg) @ _filterbank_t32(cfg)).astype(np.float64)


def logfbank(x: np.ndarray, cfg: FeatureConfig = PRESETS["thesis"], n_frames: int | None = None) -> np.ndarray:
    """LogfBank (frames × 40): the log of the mel filterbank energies (zeros floored at float eps)."""
    e = fbank(x, cfg, n_frames)
    return np.log(np.where(e == 0, EPS, e)).astype(np.float32)


def mfcc(x: np.ndarray, cfg: FeatureConfig = PRESETS["thesis"], n_frames: int | None = None) -> np.ndarray:
    """MFCC (frames × 40): orthonormal DCT-II of LogfBank, every coefficient kept, no lifter."""
    lf = logfbank(x, cfg, n_frames).astype(np.float64)
    return scipy.fft.dct(lf, type=2, norm="ortho", axis=-1).astype(np.float32)


def rms_energy(x: np.ndarray, cfg: FeatureConfig = PRESETS["thesis"], n_frames: int | None = None) -> np.ndarray:
    """Root-mean-square of each (unwindowed) analysis frame, frames × 1, same units as the signal."""
    frames = frame_signal(prepare_signal(x, replace(cfg, preemph=0.0)), cfg, n_frames)
    return np.sqrt(np.mean(frames ** 2, axis=1, keepdims=True)).astype(np.float32)


def deltas(feat: np.ndarray, width: int = 2) -> np.ndarray:
    """Regression deltas over ±width frames (HTK formula, edges repeated): a first-order Savitzky-Golay
    derivative over 2·width + 1 frames, which is that same least-squares slope."""
    feat = np.asarray(feat, dtype=np.float64)
    if len(feat) == 0:
        return feat.astype(np.float32)
    return scipy.signal.savgol_filter(feat, 2 * width + 1, 1, deriv=1, axis=0, mode="nearest").astype(np.float32)


def check_signal(x: np.ndarray, path: str | None = None, silence_rms: float = 1e-5) -> None:
    """Refuse an empty or all-silent signal with a message naming the file."""
    x = np.asarray(x)
    if x.ndim != 1:
        raise InputError(f"expected mono audio, got shape {x.shape}", path=path, hint="down-mix to one channel")
    if len(x) == 0:
        raise InputError("the audio is empty (no samples)", path=path, hint="re-export the recording")
    if not np.all(np.isfinite(x)):
        raise InputError("the audio has NaN or infinite samples", path=path, hint="re-export the recording")
    if float(np.sqrt(np.mean(np.asarray(x, np.float64) ** 2))) < silence_rms:
        raise InputError("the audio is silent (clipped to zero or muted)", path=path,
                         hint="check the recording level and the channel used")
