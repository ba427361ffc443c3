"""Device names: `KIND:ADDRESS` strings opened by FFmpeg through PyAV, and what this machine has.

    v4l2:/dev/video0            a V4L2 camera (Linux)          alsa:hw:1 / alsa:default   ALSA sound (Linux)
    avfoundation:0              a camera on macOS              pulse:default              PulseAudio
    dshow:video=Cam Name        a camera on Windows            avfoundation::0            sound on macOS
    lavfi:testsrc2=size=640x480:rate=30    lavfi:sine=frequency=440:sample_rate=48000   virtual sources

`file:PATH` plays a media file as if it were a device (in real time; its compressed frames stay as they
are). A `?key=value&key=value` tail passes demuxer options (e.g. `v4l2:/dev/video0?input_format=mjpeg&video_size=
1280x720&framerate=30`). lavfi sources run as fast as FFmpeg makes them; the worker paces them on their own
timestamps, so they behave like devices.
"""

from __future__ import annotations

import errno
import glob
import os
from dataclasses import dataclass, field
from pathlib import Path

import av

from geometry.errors import InputError

KINDS = {"v4l2": "v4l2", "video4linux2": "v4l2", "avfoundation": "avfoundation", "dshow": "dshow",
         "alsa": "alsa", "pulse": "pulse", "lavfi": "lavfi", "file": ""}


@dataclass
class DeviceSpec:
    """One device: the FFmpeg input format, its address, demuxer options, and the text it was named by."""

    fmt: str
    address: str
    options: dict[str, str] = field(default_factory=dict)
    text: str = ""

    @property
    def virtual(self) -> bool:
        """Whether the source is a lavfi graph or a file played as a device (paced by the worker, not by
        hardware)."""
        return self.fmt in ("lavfi", "")


def parse_device(text: str) -> DeviceSpec:
    """`KIND:ADDRESS[?opt=v&...]` as a DeviceSpec; an unknown kind is one line listing the known ones."""
    kind, sep, rest = text.partition(":")
    if not sep or kind.lower() not in KINDS or not rest:
        raise InputError(f"device {text!r} is not KIND:ADDRESS",
                         hint=f"kinds are {', '.join(sorted(k for k in KINDS if k != 'video4linux2'))}; "
                              "`headpose record --list-devices` lists this machine's")
    fmt = KINDS[kind.lower()]
    options: dict[str, str] = {}
    if fmt != "lavfi" and "?" in rest:
        rest, _, query = rest.partition("?")
        for item in filter(None, query.split("&")):
            k, _, v = item.partition("=")
            options[k] = v
    return DeviceSpec(fmt, rest, options, text)


def check_device(spec: DeviceSpec, what: str) -> None:
    """Refuse, before anything opens, a device kind this FFmpeg build lacks or a device node or file that
    does not exist (one InputError naming it)."""
    if spec.fmt and spec.fmt not in _formats():
        raise InputError(f"{what}: this FFmpeg build has no {spec.fmt!r} input (device {spec.text!r})",
                         hint="use another device kind (`headpose record --list-devices`)")
    if spec.fmt in ("v4l2", "") and not Path(spec.address).exists():
        raise InputError(f"{what}: device {spec.text!r} does not exist", hint="`headpose record --list-devices`")


def open_device(spec: DeviceSpec, what: str) -> av.container.InputContainer:
    """Open a device for reading; missing, busy or unsupported is one InputError naming it."""
    check_device(spec, what)
    try:
        return av.open(spec.address, format=spec.fmt or None, options=spec.options, timeout=(5.0, 5.0))
    except av.error.FFmpegError as e:
        busy = getattr(e, "errno", None) == errno.EBUSY
        why = "is busy (another program is using it)" if busy else f"cannot be opened ({e})"
        raise InputError(f"{what}: device {spec.text!r} {why}",
                         hint="close the other program" if busy else "check the name with --list-devices") from None
    except OSError as e:
        raise InputError(f"{what}: device {spec.text!r} cannot be opened ({e.strerror or e})",
                         hint="check the name with `headpose record --list-devices`") from None


def _formats() -> set[str]:
    """FFmpeg input formats of this build, each alias separately ('video4linux2,v4l2' gives both)."""
    out: set[str] = set()
    for f in av.formats_available:
        out.update(f.split(","))
    return out


def list_devices() -> list[dict[str, str]]:
    """Cameras and microphones this machine shows, plus the virtual sources; [{kind, device, name}]."""
    found = []
    have = _formats()
    if "v4l2" in have:
        for dev in sorted(glob.glob("/dev/video*")):
            name = _sysfs_name(dev)
            found.append({"kind": "camera", "device": f"v4l2:{dev}", "name": name})
    if "alsa" in have:
        for card, name in _alsa_cards():
            found.append({"kind": "microphone", "device": f"alsa:hw:{card}", "name": name})
        found.append({"kind": "microphone", "device": "alsa:default", "name": "ALSA default input"})
    if "pulse" in have:
        found.append({"kind": "microphone", "device": "pulse:default", "name": "PulseAudio default source"})
    if "avfoundation" in have:
        found.append({"kind": "camera", "device": "avfoundation:0", "name": "first AVFoundation camera"})
    found.append({"kind": "camera", "device": "lavfi:testsrc2=size=640x480:rate=30", "name": "virtual test pattern"})
    found.append({"kind": "microphone", "device": "lavfi:sine=frequency=440:sample_rate=48000",
                  "name": "virtual 440 Hz tone"})
    return found


def _sysfs_name(dev: str) -> str:
    """A V4L2 device's product name from sysfs, else ''."""
    try:
        return Path(f"/sys/class/video4linux/{os.path.basename(dev)}/name").read_text().strip()
    except OSError:
        return ""


def _alsa_cards() -> list[tuple[str, str]]:
    """(card number, name) of every ALSA card in /proc/asound/cards."""
    try:
        lines = Path("/proc/asound/cards").read_text().splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        head = line.strip().split(" ", 1)
        if head and head[0].isdigit():
            out.append((head[0], line.split(" - ", 1)[-1].strip() if " - " in line else line.strip()))
    return out
