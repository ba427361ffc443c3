"""Any frame by index: a seek gives exactly the frame a straight decode gives, for every frame incl. the last.

Real GRID clips (MPEG-1 program streams with B-frames: the demuxer's seek lands after the keyframe) and tiny
generated MPEG-1, H.264 and HEVC files with B-frames and open GOPs.
"""

from __future__ import annotations

from fractions import Fraction

import av
import numpy as np
import pytest

from capture import media
from capture.media import VideoReader

N_FRAMES = 40
GEN = {  # codec, container, encoder options (B-frames, open GOPs, short GOPs so that seeks are needed)
    "mpeg1": ("mpeg1video", "mpg", {"bf": "2", "g": "9"}),
    "h264": ("libx264", "mkv", {"x264-params": "keyint=9:min-keyint=9:scenecut=0:bframes=2:open-gop=1",
                                "preset": "ultrafast"}),
    "hevc": ("libx265", "mp4", {"x265-params": "keyint=9:min-keyint=9:scenecut=0:bframes=2:open-gop=1:log-level=none",
                                "preset": "ultrafast"}),
}


def _moving(i: int, h: int = 64, w: int = 64) -> np.ndarray:
    """A textured frame that moves, so the encoder uses its B-frames."""
    rng = np.random.default_rng(3)
    base = rng.integers(0, 255, (h, 2 * w, 3), np.uint8)
    return np.ascontiguousarray(np.roll(base, 2 * i, axis=1)[:, :w])


def _write(path, codec: str, options: dict) -> None:
    """Encode N_FRAMES moving frames with the given encoder options."""
    with av.open(str(path), "w") as out:
        s = out.add_stream(codec, rate=Fraction(25))
        s.width = s.height = 64
        s.pix_fmt = "yuv420p"
        s.options = options
        for i in range(N_FRAMES):
            for pkt in s.encode(av.VideoFrame.from_ndarray(_moving(i), format="bgr24")):
                out.mux(pkt)
        for pkt in s.encode():
            out.mux(pkt)


def _sequential(path) -> list[np.ndarray]:
    """Every frame of a straight decode from the top."""
    with av.open(str(path)) as c:
        return [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]


def _check_every_frame(path) -> None:
    """Each frame read alone (no cache, scrambled order, the last first) equals the straight decode's."""
    seq = _sequential(path)
    with VideoReader(path, cache_frames=1) as r:
        assert len(r) == len(seq)
        assert r._key.sum() > 1, "the clip needs several keyframes to test seeking"
        order = [len(seq) - 1] + list(np.random.default_rng(0).permutation(len(seq)))
        for k in order:
            assert np.array_equal(r.frame(int(k)), seq[k]), f"{path.name}: frame {k} differs"
            r._cache.clear()
            r._decoder = None  # force a seek for the next one
    with VideoReader(path) as fresh:
        assert np.array_equal(fresh.frame(len(seq) - 1), seq[-1])


@pytest.mark.parametrize("kind", sorted(GEN))
def test_generated_clips_every_frame_by_seek(tmp_path, kind):
    codec, ext, options = GEN[kind]
    path = tmp_path / f"clip.{ext}"
    _write(path, codec, options)
    _check_every_frame(path)


def test_shared_grid_clips_every_frame_by_seek(shared_data):
    clips = sorted((shared_data / "video" / "grid").glob("*.mpg"))
    if not clips:
        pytest.skip("no GRID clips in the shared data")
    for clip in clips:
        _check_every_frame(clip)


def test_keyframe_index_built_once_per_file(tmp_path, monkeypatch):
    path = tmp_path / "clip.mpg"
    _write(path, *GEN["mpeg1"][::2])
    with VideoReader(path) as a:
        first = a._keys
    calls = []
    monkeypatch.setattr(media._KeyIndex, "__init__", lambda *args: calls.append(1) or None)
    with VideoReader(path) as b:
        assert b._keys is first and not calls
