"""The capture rig as plain data: subjects, cameras, stereo pairs, frame clock, chequerboard."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from fractions import Fraction

from geometry.errors import InputError

SMPTE_RATES = {"23.976": Fraction(24000, 1001), "24": Fraction(24), "25": Fraction(25),
               "29.97": Fraction(30000, 1001), "30": Fraction(30), "50": Fraction(50),
               "59.94": Fraction(60000, 1001), "60": Fraction(60)}


@dataclass
class CameraSpec:
    """One camera of the rig (no calibration here: that lives in the store)."""

    name: str
    subject: str
    position: str = "centre"  # left / centre / right
    orientation: str = "portrait"
    width: int = 720
    height: int = 1280


@dataclass
class Subject:
    """A recorded person and the audio channel of their lavalier microphone."""

    name: str
    cameras: list[str] = field(default_factory=list)
    audio_channel: int = 0


@dataclass
class Board:
    """Calibration board: inner-corner counts and square size in mm (thesis: 10x6 squares of 20 mm).

    type "charuco" adds ArUco markers (marker_mm, OpenCV dictionary name) so partial views count;
    `squares` [cols, rows], when given, sets the inner-corner counts to squares - 1.
    """

    inner_cols: int = 9
    inner_rows: int = 5
    square_mm: float = 20.0
    type: str = "chessboard"
    marker_mm: float = 0.0
    dictionary: str = "DICT_4X4_50"
    squares: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.squares:
            self.inner_cols, self.inner_rows = int(self.squares[0]) - 1, int(self.squares[1]) - 1


@dataclass
class Rig:
    """Subjects, cameras and stereo pairs on one frame clock."""

    subjects: list[Subject] = field(default_factory=list)
    cameras: list[CameraSpec] = field(default_factory=list)
    pairs: list[tuple[str, str]] = field(default_factory=list)
    fps: str = "59.94"
    drop_frame: bool = True
    audio_rate_hz: int = 16000

    @property
    def frame_rate(self) -> Fraction:
        """Exact frame rate (e.g. 60000/1001 for 59.94)."""
        return SMPTE_RATES[self.fps]

    def camera(self, name: str) -> CameraSpec:
        """The camera called `name`."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"no camera named {name!r} in the rig", hint=f"cameras are {self.camera_names()}")

    def camera_names(self, subject: str | None = None) -> list[str]:
        """Camera names, optionally of one subject."""
        return [c.name for c in self.cameras if subject is None or c.subject == subject]

    def validate(self) -> None:
        """Raise InputError when the rig is inconsistent."""
        if self.fps not in SMPTE_RATES:
            raise InputError(f"unknown frame rate {self.fps!r}", hint=f"use one of {sorted(SMPTE_RATES)}")
        names = self.camera_names()
        if len(set(names)) != len(names):
            raise InputError("camera names must be unique")
        for a, b in self.pairs:
            if a not in names or b not in names:
                raise InputError(f"stereo pair {a}-{b} names a camera not in the rig")
        for c in self.cameras:
            if c.subject not in [s.name for s in self.subjects]:
                raise InputError(f"camera {c.name} belongs to unknown subject {c.subject!r}")

    def to_dict(self) -> dict:
        """TOML-ready dictionary."""
        d = asdict(self)
        d["pairs"] = [list(p) for p in self.pairs]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Rig:
        """Inverse of to_dict."""
        return cls(subjects=[Subject(**s) for s in d.get("subjects", [])],
                   cameras=[CameraSpec(**c) for c in d.get("cameras", [])],
                   pairs=[tuple(p) for p in d.get("pairs", [])], fps=str(d.get("fps", "59.94")),
                   drop_frame=bool(d.get("drop_frame", True)), audio_rate_hz=int(d.get("audio_rate_hz", 16000)))


def dyadic_rig(width: int = 720, height: int = 1280, subjects: tuple[str, ...] = ("A", "B")) -> Rig:
    """The thesis rig: per subject left/centre/right portrait cameras, pairs left-centre and centre-right."""
    rig = Rig()
    for i, s in enumerate(subjects):
        cams = [f"{s}_{p}" for p in ("left", "centre", "right")]
        rig.subjects.append(Subject(name=s, cameras=cams, audio_channel=i))
        for cam, pos in zip(cams, ("left", "centre", "right")):
            rig.cameras.append(CameraSpec(name=cam, subject=s, position=pos, width=width, height=height))
        rig.pairs += [(cams[0], cams[1]), (cams[1], cams[2])]
    return rig
