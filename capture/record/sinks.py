"""Writers that leave a playable file behind whatever happens: Matroska video, WAV, capture timestamps.

Matroska clusters are closed every second and every packet is flushed to the kernel, so a process killed
with -9 leaves a file FFmpeg reads up to its last second. The WAV writer rewrites its header's sizes twice
a second (a killed file reads up to its last update). Capture timestamps are CSV lines, flushed likewise.
"""

from __future__ import annotations

import os
import struct
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

FLUSH_S = 0.5
RAW_CODECS = {"rawvideo", "wrapped_avframe"}
PASSTHROUGH = {"mjpeg", "h264", "hevc"}
ENCODERS = {  # settings' codec -> (FFmpeg encoder, pixel format, options)
    "h264": ("libx264", "yuv420p", {"preset": "ultrafast", "tune": "zerolatency"}),
    "ffv1": ("ffv1", "yuv420p", {"level": "1", "g": "1"}),
    "mjpeg": ("mjpeg", "yuvj420p", {}),
    "rawvideo": ("rawvideo", "yuv420p", {}),
}


class VideoSink:
    """One camera's Matroska file: packets passed through, or frames encoded with the chosen codec."""

    def __init__(self, path: Path, fps: Fraction, *, codec: str = "h264", crf: int = 18,
                 template: Any = None, width: int = 0, height: int = 0) -> None:
        self.path = Path(path)
        self.fps = Fraction(fps)
        self.out = av.open(str(self.path), "w", format="matroska",
                           options={"flush_packets": "1", "cluster_time_limit": "1000"})
        self.passthrough = template is not None
        if self.passthrough:
            self.stream = self.out.add_stream_from_template(template)
        else:
            name, pix, opts = ENCODERS[codec]
            opts = dict(opts)
            if codec == "h264":
                opts.update(crf=str(crf), g=str(max(1, round(float(fps)))))
            self.stream = self.out.add_stream(name, rate=self.fps, options=opts)
            self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, pix
            self.stream.thread_count = 1
        self.stream.time_base = 1 / self.fps
        self.grid = Fraction(1) / self.fps  # frames and packets carry grid indices in this time base (the
        # muxer's own stream time base, 1/1000 for Matroska, is only known after the header is written)
        if not self.passthrough:
            self.stream.codec_context.open()  # the encoder's set-up cost is paid before the take starts
        self.pix_fmt = None if self.passthrough else self.stream.pix_fmt

    def write_frame(self, frame: av.VideoFrame, index: int) -> None:
        """Encode one frame at take-grid position `index` (its presentation time is index / fps)."""
        if frame.format.name != self.pix_fmt:
            frame = frame.reformat(format=self.pix_fmt)
        frame.pts = index
        frame.time_base = self.grid
        for pkt in self.stream.encode(frame):
            self.out.mux(pkt)

    def write_packet(self, packet: av.Packet, index: int) -> None:
        """Store a device's compressed packet unchanged, at grid position `index`."""
        packet.stream = self.stream
        packet.pts = packet.dts = index
        packet.time_base = self.grid
        self.out.mux(packet)

    def close(self) -> None:
        """Flush the encoder and close the file (its index and duration written)."""
        try:
            if not self.passthrough:
                for pkt in self.stream.encode(None):
                    self.out.mux(pkt)
        finally:
            self.out.close()

    def size(self) -> int:
        """Bytes on disk so far."""
        try:
            return os.path.getsize(self.path)
        except OSError:
            return 0


class WavSink:
    """16-bit PCM WAV written as it arrives; the header's sizes are rewritten every FLUSH_S."""

    def __init__(self, path: Path, rate_hz: int, channels: int = 1) -> None:
        self.path = Path(path)
        self.rate_hz, self.channels = int(rate_hz), int(channels)
        self.fh = open(self.path, "wb")  # noqa: SIM115 - held open for the whole take
        self.samples = 0
        self._last = 0.0
        self._header()

    def _header(self) -> None:
        """Write (or rewrite) the 44-byte RIFF header for the samples written so far, then flush."""
        data = self.samples * self.channels * 2
        pos = self.fh.tell()
        self.fh.seek(0)
        self.fh.write(b"RIFF" + struct.pack("<I", 36 + data) + b"WAVEfmt "
                      + struct.pack("<IHHIIHH", 16, 1, self.channels, self.rate_hz,
                                    self.rate_hz * self.channels * 2, self.channels * 2, 16)
                      + b"data" + struct.pack("<I", data))
        if pos > 44:
            self.fh.seek(pos)
        self.fh.flush()
        self._last = time.monotonic()

    def write(self, pcm: np.ndarray) -> None:
        """Append int16 samples (n, channels) or (n,)."""
        pcm = np.ascontiguousarray(pcm, np.int16)
        self.fh.write(pcm.tobytes())
        self.samples += pcm.shape[0]
        if time.monotonic() - self._last >= FLUSH_S:
            self._header()

    def close(self) -> None:
        """Final header and close."""
        try:
            self._header()
        finally:
            self.fh.close()

    def size(self) -> int:
        """Bytes written so far."""
        return 44 + self.samples * self.channels * 2


class TimestampLog:
    """`<stream>.times.csv` beside the media: one line per frame / audio block with its capture time.

    Columns: index (frame on the take grid, or first sample of the block), media_s (the device's own
    timestamp from the stream's first kept unit), capture_s (CLOCK_MONOTONIC when it arrived, s)."""

    def __init__(self, path: Path, header: str) -> None:
        self.fh = open(path, "w", encoding="utf-8")  # noqa: SIM115 - held open for the whole take
        self.fh.write(f"# {header}\nindex,media_s,capture_s\n")
        self._last = 0.0

    def add(self, index: int, media_s: float, capture_s: float) -> None:
        """One line; flushed to the kernel every FLUSH_S."""
        self.fh.write(f"{index},{media_s:.6f},{capture_s:.6f}\n")
        now = time.monotonic()
        if now - self._last >= FLUSH_S:
            self.fh.flush()
            self._last = now

    def close(self) -> None:
        """Flush and close."""
        self.fh.close()


def read_times(path: Path) -> np.ndarray:
    """A timestamp log as an (n, 3) float array (index, media_s, capture_s); a torn last line is skipped."""
    rows = []
    try:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("#", "index")):
                    continue
                parts = line.strip().split(",")
                if len(parts) == 3:
                    try:
                        rows.append([float(p) for p in parts])
                    except ValueError:
                        break
    except OSError:
        pass
    return np.asarray(rows, np.float64).reshape(-1, 3)
