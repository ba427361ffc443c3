"""Media readers and writers: one video reader interface (PyAV / FFmpeg) and audio at 16 kHz.

`VideoReader` gives frame-accurate random access by frame index for intra-only and long-GOP codecs
alike (B-frames, open GOPs): once per file it demuxes (without decoding) the packet timestamps to map
index <-> pts and find the keyframes (cached for the process), seeks to the nearest keyframe at or before
the target whose seek is checked to land on it, and decodes forward; recently decoded frames are cached.
Audio is read with soundfile and resampled with scipy's polyphase resampler.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import soundfile as sf

from capture.rates import RATES, as_fraction
from geometry.errors import InputError

AUDIO_RATE_HZ = 16000
_DECODER_THREADS = 0  # threads per video decoder (0: FFmpeg's choice, one per core)


def set_decoder_threads(n: int) -> None:
    """Threads each VideoReader opened from now on decodes with (0: FFmpeg's choice). Worker processes that
    each decode their own stream set 1, so that n workers on n cores do not run n x cores decoder threads."""
    global _DECODER_THREADS
    _DECODER_THREADS = max(0, int(n))


def _threads(stream) -> None:
    """Set a video stream's decoder threading (frame and slice threads; a count when one was set)."""
    stream.thread_type = "AUTO"
    if _DECODER_THREADS:
        stream.thread_count = _DECODER_THREADS


class VideoReader:
    """Frame-accurate random access to a video file's frames (BGR uint8, H x W x 3; RGB when asked)."""

    def __init__(self, path: str | os.PathLike, cache_frames: int = 32, pixel_format: str = "bgr24") -> None:
        """pixel_format: any of FFmpeg's ("bgr24", "rgb24", "gray", ...), or "luma": the decoder's own luma
        plane, uncopied and unconverted, with its levels in `grey_levels` (for readers that only look at
        parts of each frame and can map those few pixels themselves)."""
        self.path = Path(path)
        self.pixel_format = pixel_format
        self.grey_levels = (0, 255)  # black and white levels of "luma" frames (studio range: 16, 235)
        if not self.path.exists():
            raise InputError("video file not found", path=self.path, hint="check the path, or relink the take")
        try:
            self._container = av.open(str(self.path))
        except (av.error.FFmpegError, OSError) as e:
            raise InputError(f"not a readable video ({e})", path=self.path,
                             hint="re-export the file, or check that it was copied completely") from None
        if not self._container.streams.video:
            self._container.close()
            raise InputError("the file has no video stream", path=self.path)
        self._stream = self._container.streams.video[0]
        _threads(self._stream)
        self._keys = _key_index(self.path, self._container, self._stream)
        self._pts, self._key = self._keys.pts, self._keys.key
        if len(self._pts) == 0:
            self._container.close()
            raise InputError("the video has no frames (empty or truncated)", path=self.path)
        self._pts_to_index = {int(p): i for i, p in enumerate(self._pts)}
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_frames = cache_frames
        self._decoder: Iterator | None = None
        self._next_index = -1
        self.width = int(self._stream.codec_context.width)
        self.height = int(self._stream.codec_context.height)

    # -- metadata ---------------------------------------------------------------------------------
    @property
    def fps(self) -> Fraction:
        """Nominal frame rate (a table rate when within 0.1 %, e.g. NTSC n·1000/1001)."""
        rate = self._stream.average_rate or self._stream.guessed_rate or self._stream.base_rate
        return snap_rate(Fraction(rate))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    @property
    def start_timecode(self) -> str | None:
        """Start timecode from the container or stream metadata, when the file carries one."""
        metas = [self._stream.metadata, self._container.metadata]
        metas += [s.metadata for s in self._container.streams.data]
        for meta in metas:
            for key, value in meta.items():
                if key.lower() == "timecode" and value:
                    return value
        return None

    @property
    def declared_frames(self) -> int:
        """Frame count the container header promises (from its duration), 0 when it says nothing."""
        if self._stream.frames:
            return int(self._stream.frames)
        if self._container.duration:
            return int(round(self._container.duration / 1e6 * float(self.fps)))
        return 0

    @property
    def truncated(self) -> bool:
        """Whether fewer frames were found than the header declares (a file cut short in copying)."""
        declared = self.declared_frames
        return declared > 0 and len(self._pts) < declared - 2

    @property
    def constant_rate(self) -> bool:
        """Whether the frame timestamps are evenly spaced (variable-frame-rate files are not)."""
        if len(self._pts) < 3:
            return True
        d = np.diff(self._pts)
        return bool(np.all(np.abs(d - np.median(d)) <= max(1, 0.01 * np.median(d))))

    def __len__(self) -> int:
        return len(self._pts)

    # -- frames -----------------------------------------------------------------------------------
    def frame(self, index: int) -> np.ndarray:
        """The frame at `index` (0-based), uint8 in the reader's pixel format (BGR by default).

        Exactly the frame a straight decode from the top gives: decoding starts at a keyframe whose seek was
        checked to land on it (see `_KeyIndex`), frames before that keyframe are dropped.
        """
        index = int(index)
        if not 0 <= index < len(self._pts):
            raise IndexError(f"{self.path}: frame {index} outside 0..{len(self._pts) - 1}")
        hit = self._cache.get(index)
        if hit is not None:
            self._cache.move_to_end(index)
            return hit
        if self._decoder is None or not (0 <= index - self._next_index < 16):
            self._seek(index)
            if self._next_index == index + 1 and index in self._cache:  # the seek decoded it (a keyframe)
                return self._cache[index]
        while True:
            img, i = self._decode_next()
            if i == index:
                return img
            if i > index:  # stream timestamps disagree with the index: decode from the top
                self._seek(index, exact=True)

    def _seek(self, index: int, exact: bool = False) -> None:
        """Position the decoder on a keyframe at or before `index` whose seek lands on it (else the top)."""
        key = -1 if exact else self._keys.key_before(index)
        while key > 0:
            if self._try_key(key):
                return
            key = self._keys.key_before(key - 1)  # the seek landed late or on nothing: an earlier keyframe
        self._reopen()
        self._decoder = self._container.decode(self._stream)
        self._next_index = 0

    def _reopen(self) -> None:
        """Open the file afresh (a seek to 0 lands late in e.g. MPEG program streams)."""
        self._container.close()
        self._container = av.open(str(self.path))
        self._stream = self._container.streams.video[0]
        _threads(self._stream)

    def _try_key(self, key: int) -> bool:
        """Seek for keyframe `key` (index); True, with the decoder just past it (cached), when it came out first.

        The demuxer's seek lands where it likes (MPEG program streams: after the keyframe, so decoding begins
        a GOP late), so each seek target is checked once per file: the first frame at or after the keyframe's
        timestamp must be that keyframe. Earlier frames (leading B-frames of an open GOP) are dropped.
        """
        target_pts = int(self._pts[key])
        for ts in self._keys.seek_targets(key):
            if ts is None:
                continue
            try:
                self._container.seek(ts, stream=self._stream, backward=True, any_frame=False)
            except av.error.FFmpegError:
                self._reopen()
                continue
            self._decoder = self._container.decode(self._stream)
            self._next_index = key
            got = self._first_at_or_after(target_pts)
            if got is not None and int(got.pts) == target_pts:
                self._keys.landed(key, ts)
                self._keep(got, key)
                return True
            self._keys.missed(key, ts)
        self._decoder = None
        return False

    def _first_at_or_after(self, pts: int):
        """The first decoded frame with a timestamp >= pts (None when decoding ends first)."""
        try:
            for _ in range(256):
                fr = next(self._decoder)
                if fr.pts is not None and int(fr.pts) >= pts:
                    return fr
        except (StopIteration, av.error.FFmpegError):
            pass
        return None

    def _decode_next(self) -> tuple[np.ndarray, int]:
        """Decode one frame, cache it, and return it with its index."""
        try:
            fr = next(self._decoder)
        except (StopIteration, av.error.FFmpegError):
            self._decoder = None
            raise InputError("video ended early (truncated or damaged file)", path=self.path) from None
        i = self._pts_to_index.get(int(fr.pts), -1) if fr.pts is not None else self._next_index
        return self._keep(fr, i), i

    def _keep(self, fr: av.VideoFrame, i: int) -> np.ndarray:
        """Convert a decoded frame to the reader's format and cache it as frame i (when i >= 0)."""
        img = None
        if self.pixel_format == "luma":
            img, self.grey_levels = luma_plane(fr) or (fr.to_ndarray(format="gray"), (0, 255))
        elif self.pixel_format == "gray":
            img = luma(fr)
        if img is None:
            img = fr.to_ndarray(format=self.pixel_format)
        if i >= 0:
            self._next_index = i + 1
            self._cache[i] = img
            if len(self._cache) > self._cache_frames:
                self._cache.popitem(last=False)
        return img

    def __iter__(self) -> Iterator[np.ndarray]:
        """All frames in order (sequential decode, no seeking)."""
        for i in range(len(self)):
            yield self.frame(i)

    def close(self) -> None:
        """Release the file."""
        self._container.close()

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _KeyIndex:
    """A file's frame timestamps, keyframes and which seek timestamp lands on each keyframe (learnt on use).

    Built once per file (one demux pass, no decoding) and kept for the process (`_key_index`), so every
    reader of that file shares it, seek checks included.
    """

    def __init__(self, pts: np.ndarray, key: np.ndarray, dts: np.ndarray) -> None:
        self.pts, self.key = pts, key
        self.key_idx = np.flatnonzero(key)
        self._dts = dts  # decode timestamp of each frame's packet (presentation order), -1 where unknown
        self._good: dict[int, int] = {}  # keyframe index -> the seek timestamp that lands on it
        self._bad: set[tuple[int, int]] = set()  # (keyframe, timestamp) pairs that landed elsewhere

    def key_before(self, index: int) -> int:
        """The last keyframe at or before frame `index` (-1: none)."""
        pos = int(np.searchsorted(self.key_idx, index, side="right")) - 1
        return int(self.key_idx[pos]) if pos >= 0 else -1

    def seek_targets(self, key: int) -> list[int | None]:
        """Seek timestamps to try for keyframe `key`, the one known to work first: its own pts, its packet's
        dts, and the previous keyframe's pts (lands inside the previous GOP; the decoder resumes at `key`)."""
        if key in self._good:
            return [self._good[key]]
        prev = self.key_before(key - 1)
        cands = [int(self.pts[key]), int(self._dts[key]) if self._dts[key] >= 0 else None,
                 int(self.pts[prev]) if prev > 0 else None]
        seen: list[int | None] = []
        for c in cands:
            if c is not None and c not in seen and (key, c) not in self._bad:
                seen.append(c)
        return seen

    def landed(self, key: int, ts: int) -> None:
        """Remember that seeking to `ts` lands on keyframe `key`."""
        self._good[key] = ts

    def missed(self, key: int, ts: int) -> None:
        """Remember that seeking to `ts` does not land on keyframe `key`."""
        self._bad.add((key, ts))
        self._good.pop(key, None)


_KEY_INDEXES: OrderedDict[tuple[str, int, int], _KeyIndex] = OrderedDict()


def _key_index(path: Path, container, stream) -> _KeyIndex:
    """The cached keyframe index of a file (keyed by path, size and modification time), built on first use."""
    st = path.stat()
    tag = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    found = _KEY_INDEXES.get(tag)
    if found is not None:
        _KEY_INDEXES.move_to_end(tag)
        return found
    pts, key, dts = [], [], []
    try:
        for pkt in container.demux(stream):
            if pkt.pts is None or pkt.size == 0:
                continue
            pts.append(pkt.pts)
            key.append(bool(pkt.is_keyframe))
            dts.append(-1 if pkt.dts is None else pkt.dts)
    except av.error.FFmpegError:
        pass  # truncated tail: keep the packets read so far
    order = np.argsort(pts, kind="stable")
    container.seek(0, stream=stream)
    index = _KeyIndex(np.asarray(pts, np.int64)[order], np.asarray(key, bool)[order],
                      np.asarray(dts, np.int64)[order])
    _KEY_INDEXES[tag] = index
    if len(_KEY_INDEXES) > 256:
        _KEY_INDEXES.popitem(last=False)
    return index


_YUV8 = {"yuv420p", "yuv422p", "yuv444p", "yuv440p", "yuv411p", "yuv410p",
         "yuvj420p", "yuvj422p", "yuvj444p", "yuvj440p"}


def luma_plane(fr: av.VideoFrame) -> tuple[np.ndarray, tuple[int, int]] | None:
    """An 8-bit planar YUV frame's luma plane as it is (no copy) and its (black, white) levels: (16, 235) for
    studio range, (0, 255) for full (JPEG) range; None for other formats."""
    if fr.format.name not in _YUV8:
        return None
    plane = fr.planes[0]
    y = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)[:, : plane.width]
    full = fr.format.name.startswith("yuvj") or fr.color_range == 2
    return y, ((0, 255) if full else (16, 235))


def luma(fr: av.VideoFrame) -> np.ndarray | None:
    """Full-range grey of an 8-bit planar YUV frame straight from its luma plane (None for other formats).

    The same values as FFmpeg's conversion to "gray" (studio-range luma expanded to 0-255), without its
    pass over the whole picture: cheaper than decoding to BGR.
    """
    found = luma_plane(fr)
    if found is None:
        return None
    y, levels = found
    if levels == (0, 255):
        return y.copy()
    return cv2.convertScaleAbs(cv2.subtract(y, 16), alpha=255 / 219)  # 16..235 -> 0..255, rounded, saturated


def snap_rate(rate: Fraction) -> Fraction:
    """Snap a rate measured from coarse container timestamps (e.g. MKV's 1 ms) to the SMPTE rate within 0.1 %."""
    for exact in RATES.values():
        if abs(float(rate) - float(exact)) <= 1e-3 * float(exact):
            return exact
    return as_fraction(rate)


def write_video(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: Fraction, *, codec: str = "ffv1",
                start_timecode: str | None = None, crf: int = 18, preset: str = "veryfast",
                audio: tuple[np.ndarray, int] | None = None) -> int:
    """Encode BGR uint8 frames (and optionally a mono scratch audio track) to a video file; returns the frame count.

    codec "ffv1" (lossless, .mkv), "h264" (.mp4/.mov/.mkv), "mjpeg" (.avi), "prores" (.mov).
    `start_timecode` is written as container metadata (MOV/MP4 get a timecode track).
    `audio` = (samples in [-1, 1], rate_hz) is stored as 16-bit PCM (AAC in .mp4). `preset`: x264's speed preset
    for "h264" (veryfast: small files; ultrafast: ~2.5x faster to encode, ~4x larger, no B-frames).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise InputError("no frames to write", path=path)
    out = av.open(str(path), "w")
    if start_timecode:
        out.metadata["timecode"] = start_timecode
    names = {"ffv1": ("ffv1", "bgr0"), "h264": ("libx264", "yuv420p"), "mjpeg": ("mjpeg", "yuvj444p"),
             "prores": ("prores_ks", "yuv422p10le")}
    name, pix = names.get(codec, (codec, "yuv420p"))
    stream = out.add_stream(name, rate=as_fraction(fps))
    stream.height, stream.width = first.shape[:2]
    stream.pix_fmt = pix
    if start_timecode:
        stream.metadata["timecode"] = start_timecode
    if codec == "h264":
        stream.options = {"crf": str(crf), "preset": preset}
    if codec == "mjpeg":
        stream.options = {"q:v": "2"}
    astream = None
    if audio is not None:
        acodec = "aac" if path.suffix.lower() == ".mp4" else "pcm_s16le"
        astream = out.add_stream(acodec, rate=int(audio[1]))
        astream.layout = "mono"
    n = 0
    try:
        for img in _chain(first, frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
            for pkt in stream.encode(frame):
                out.mux(pkt)
            n += 1
        for pkt in stream.encode():
            out.mux(pkt)
        if astream is not None:
            _encode_audio(out, astream, audio[0], int(audio[1]))
    finally:
        out.close()
    return n


def _chain(first: np.ndarray, rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    """The first frame followed by the rest."""
    yield first
    yield from rest


def _encode_audio(out, astream, samples: np.ndarray, rate: int, chunk: int = 1024) -> None:
    """Encode mono float samples into an open container's audio stream."""
    pcm = (np.clip(np.asarray(samples, np.float64), -1, 1) * 32767).astype(np.int16)
    for start in range(0, len(pcm), chunk):
        block = pcm[start:start + chunk][None, :]
        frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(block), format="s16", layout="mono")
        frame.sample_rate = rate
        frame.pts = start
        for pkt in astream.encode(frame):
            out.mux(pkt)
    for pkt in astream.encode():
        out.mux(pkt)


def read_audio(path: str | os.PathLike, target_rate: int = AUDIO_RATE_HZ, *, channel: int | None = None,
               mixdown: bool = False) -> tuple[np.ndarray, int]:
    """Mono float32 samples in [-1, 1] at `target_rate` (polyphase resampling) and that rate.

    A multi-channel file needs `channel` (which one to take) or `mixdown=True`; otherwise it is refused.
    """
    path = Path(path)
    if not path.exists():
        raise InputError("audio file not found", path=path, hint="check the path, or relink the take")
    try:
        data, rate = sf.read(str(path), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError) as e:
        try:
            data, rate = extract_audio(path)
            data = data[:, None] if data.ndim == 1 else data
        except InputError:
            raise InputError(f"not a readable audio file ({e})", path=path) from None
    if data.shape[0] == 0:
        raise InputError("the audio file is empty", path=path, hint="re-export the recording")
    if data.shape[1] > 1:
        if channel is not None:
            if not 0 <= channel < data.shape[1]:
                raise InputError(f"channel {channel} requested but the file has {data.shape[1]}", path=path)
            data = data[:, channel]
        elif mixdown:
            data = data.mean(axis=1)
        else:
            raise InputError(f"the audio file has {data.shape[1]} channels; a mono lavalier track is expected",
                             path=path, hint="name the channel to use, or down-mix it")
    else:
        data = data[:, 0]
    return resample(data, int(rate), target_rate), target_rate


def resample(samples: np.ndarray, rate: int, target_rate: int) -> np.ndarray:
    """Polyphase resampling (scipy.signal.resample_poly) from `rate` to `target_rate` Hz."""
    if rate == target_rate:
        return np.asarray(samples, np.float32)
    from scipy.signal import resample_poly  # imported here: scipy.signal costs seconds, most readers need none

    ratio = Fraction(target_rate, rate)
    return resample_poly(samples, ratio.numerator, ratio.denominator).astype(np.float32)


def write_wav(path: str | os.PathLike, samples: np.ndarray, rate: int, subtype: str = "PCM_16") -> None:
    """Write mono (or N x C) float samples in [-1, 1] as a WAV file."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    sf.write(str(path), np.clip(np.asarray(samples), -1.0, 1.0), int(rate), subtype=subtype)


def extract_audio(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """The first audio stream of a container (MP4/MKV/MOV, MP3...): (samples x channels float32 in [-1, 1], rate)."""
    path = Path(path)
    try:
        with av.open(str(path)) as c:
            if not c.streams.audio:
                raise InputError("the file has no audio stream", path=path, hint="give a file with a sound track")
            s = c.streams.audio[0]
            chunks = [_frame_samples(f) for f in c.decode(s)]
            rate = s.rate
    except av.error.FFmpegError as e:
        raise InputError(f"cannot decode the audio ({str(e)[:100]})", path=path,
                         hint="use a WAV/FLAC/MP3 file or a video with an audio track") from None
    if not chunks:
        raise InputError("the audio stream is empty", path=path, hint="re-export the recording")
    return np.concatenate(chunks, axis=0), int(rate)


def _frame_samples(fr: av.AudioFrame) -> np.ndarray:
    """One decoded audio frame as samples x channels float32 in [-1, 1] (planar or packed, int or float)."""
    data = fr.to_ndarray()
    channels = len(fr.layout.channels)
    data = data if fr.format.is_planar else data.reshape(-1, channels).T
    if data.dtype.kind in "iu":
        half = (float(np.iinfo(data.dtype).max) - float(np.iinfo(data.dtype).min) + 1.0) / 2.0  # 32768 for s16
        zero = half if data.dtype.kind == "u" else 0.0  # unsigned 8-bit is centred on 128
        data = (data.astype(np.float64) - zero) / half
    return np.ascontiguousarray(data.T, dtype=np.float32)


def wav_truncation_warning(path: str | os.PathLike) -> str | None:
    """A warning when a RIFF/WAVE file holds fewer audio bytes than its header declares (a cut-off copy)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(12)
            if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
                return None
            size = path.stat().st_size
            while True:
                chunk = fh.read(8)
                if len(chunk) < 8:
                    return None
                length = int.from_bytes(chunk[4:8], "little")
                if chunk[:4] == b"data":
                    have = size - fh.tell()
                    if length != 0xFFFFFFFF and have < length:
                        return (f"the WAV is truncated: {have} of {length} audio bytes are present "
                                f"({100 * have / length:.0f} %); copy it again from the recorder")
                    return None
                fh.seek(length + (length & 1), 1)
    except OSError:
        return None
