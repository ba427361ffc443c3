"""SMPTE linear timecode (LTC) on an audio signal: decode it (the session's timecode source) and make it.

LTC sends one 80-bit word per frame in biphase-mark code: the level flips at every bit boundary and once
more in the middle of a 1. The last 16 bits are the sync word 0011111111111101; the first 64 carry the
time (BCD, least significant bit first) and user bits. The word starts with the frame it names.
`decode` finds every complete word in a block of samples: [(sample where the word starts, "HH:MM:SS:FF")].
"""

from __future__ import annotations

import numpy as np

SYNC = [0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 1]
FIELDS = ((0, 4, 1), (8, 2, 10), (16, 4, 1), (24, 3, 10), (32, 4, 1), (40, 3, 10), (48, 4, 1), (56, 2, 10))


def _bits(tc: str) -> list[int]:
    """The 80 bits of one frame's word (user bits and flags zero)."""
    hh, mm, ss, ff = (int(x) for x in tc.replace(";", ":").split(":"))
    bits = [0] * 80
    for value, (lo_bit, hi_bit) in zip((ff, ss, mm, hh), ((0, 8), (16, 24), (32, 40), (48, 56)), strict=True):
        for i in range(4):
            bits[lo_bit + i] = (value % 10 >> i) & 1
        for i in range(3 if lo_bit in (16, 32) else 2):
            bits[hi_bit + i] = (value // 10 >> i) & 1
    bits[64:] = SYNC
    return bits


def encode(timecodes: list[str], fps: float, rate_hz: int, amplitude: float = 0.5) -> np.ndarray:
    """LTC audio (float32) for consecutive frames named by `timecodes`, at `fps` frames a second."""
    out = []
    level = 1.0
    cell = rate_hz / (fps * 80)
    pos = 0.0
    for tc in timecodes:
        for b in _bits(tc):
            n = int(round(pos + cell)) - int(round(pos))
            level = -level
            if b:
                half = n // 2
                out += [level] * half
                level = -level
                out += [level] * (n - half)
            else:
                out += [level] * n
            pos += cell
    return (np.asarray(out, np.float32) * amplitude)


def decode(samples: np.ndarray, fps: float, rate_hz: int) -> list[tuple[int, str]]:
    """Every complete LTC word in `samples`: (sample index where it starts, "HH:MM:SS:FF")."""
    x = np.asarray(samples, np.float64).reshape(-1)
    if x.size < 2:
        return []
    lo, hi = np.percentile(x, [5, 95])
    x = x - 0.5 * (lo + hi)                       # the middle of the two levels (a median sits on one of them)
    edges = np.nonzero(np.diff(np.signbit(x)))[0] + 1
    if edges.size < 3:
        return []
    cell = rate_hz / (fps * 80)
    bits: list[int] = []
    starts: list[int] = []
    i = 0
    gaps = np.diff(edges)
    while i < gaps.size:
        if gaps[i] > 0.75 * cell:                 # a whole cell without a flip in the middle: 0
            bits.append(0)
            starts.append(int(edges[i]))
            i += 1
        elif i + 1 < gaps.size and gaps[i + 1] <= 0.75 * cell:   # two half cells: 1
            bits.append(1)
            starts.append(int(edges[i]))
            i += 2
        else:                                      # out of step: resynchronise on the next edge
            i += 1
    out = []
    arr = np.asarray(bits)
    for k in range(64, arr.size - 15):
        if arr[k] == 0 and arr[k + 1] == 0 and list(arr[k:k + 16]) == SYNC:
            word = arr[k - 64:k]
            val = [sum(int(word[lo + j]) << j for j in range(n)) for lo, n, _ in FIELDS]
            ff, ss, mm, hh = val[0] + 10 * val[1], val[2] + 10 * val[3], val[4] + 10 * val[5], val[6] + 10 * val[7]
            out.append((starts[k - 64], f"{hh:02d}:{mm:02d}:{ss:02d}:{ff:02d}"))
    return out


class LtcClock:
    """Time of day read live from LTC on an audio input (a device, or a file played in real time).

    A thread reads the input, decodes each block and keeps the newest word with the CLOCK_MONOTONIC time
    of its first sample; `now()` is that word's time plus the time since."""

    def __init__(self, device: str, fps: float, wait_s: float = 3.0) -> None:
        import threading
        import time

        from capture.record.devices import open_device, parse_device
        from geometry.errors import InputError

        self.fps = float(fps)
        self.spec = parse_device(device)
        self.container = open_device(self.spec, "timecode input")
        if not self.container.streams.audio:
            raise InputError(f"timecode input {device!r} gives no audio")
        self.latest: tuple[float, float] | None = None   # (monotonic s of a word's start, its seconds of day)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ltc", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + wait_s
        while self.latest is None and time.monotonic() < deadline and self._thread.is_alive():
            time.sleep(0.01)
        if self.latest is None:
            self.close()
            raise InputError(f"no LTC found on {device!r} within {wait_s:g} s",
                             hint="check the timecode cable and level, or log against the wall clock")

    def _run(self) -> None:
        """Read, pace (virtual inputs), decode; keep the newest word."""
        import time

        import av

        from capture.timecode import to_frames

        stream = self.container.streams.audio[0]
        rate = int(stream.codec_context.sample_rate)
        resampler = av.AudioResampler(format="s16", layout="mono", rate=rate)
        word = int(rate / self.fps)  # samples per LTC word (one frame)
        buf = np.zeros(0, np.float32)
        t0 = time.monotonic()
        try:
            for packet in self.container.demux(stream):
                if self._stop.is_set():
                    break
                if self.spec.virtual and packet.pts is not None:
                    due = t0 + float(packet.pts * packet.time_base)
                    if due > time.monotonic():
                        time.sleep(due - time.monotonic())
                for fr in packet.decode():
                    for out in resampler.resample(fr):
                        buf = np.concatenate([buf, out.to_ndarray().reshape(-1).astype(np.float32)])
                now = time.monotonic()
                words = decode(buf, self.fps, rate)
                if words:
                    s, tc = words[-1]
                    self.latest = (now - (buf.size - s) / rate, to_frames(tc, self._rate()) / self.fps)
                buf = buf[-3 * word:]
        except av.error.FFmpegError:
            pass

    def _rate(self):
        """The frame rate as capture.timecode wants it."""
        from fractions import Fraction

        from capture.rates import NTSC_DENOMINATOR

        return Fraction(self.fps).limit_denominator(NTSC_DENOMINATOR)

    def now(self) -> tuple[float, str]:
        """(seconds of the day by the timecode, HH:MM:SS:FF)."""
        import time

        from capture.timecode import from_frames

        mono, sod = self.latest
        sod += time.monotonic() - mono
        return sod, from_frames(int(sod * self.fps), self._rate(), drop_frame=False)

    def close(self) -> None:
        """Stop reading."""
        self._stop.set()
        self._thread.join(timeout=2)
        self.container.close()
