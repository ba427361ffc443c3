"""The capture rig as plain data: subjects, cameras, stereo pairs, frame clock, chequerboard."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from fractions import Fraction

from capture.rates import NTSC_DENOMINATOR, RATES, THESIS_RATE, drop_frame_default
from capture.rates import parse_rate as _parse_rate
from capture.rates import rate_label as rate_name
from geometry.errors import InputError

SMPTE_RATES = RATES  # one table of rates: capture/rates.py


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
    fps: str = THESIS_RATE
    drop_frame: bool = True
    audio_rate_hz: int = 16000

    @property
    def frame_rate(self) -> Fraction:
        """Exact frame rate (the table's rational, e.g. NTSC n·1000/1001)."""
        return _parse_rate(self.fps)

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
        self.fps = rate_name(_parse_rate(self.fps))
        names = self.camera_names()
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise InputError(f"camera {twice[0]!r} is named twice in the rig", hint="give every camera its own name")
        owner = {c.name: c.subject for c in self.cameras}
        for a, b in self.pairs:
            if a not in names or b not in names:
                raise InputError(f"stereo pair {a}-{b} names a camera not in the rig",
                                 hint=f"cameras are {names}")
            if a == b:
                raise InputError(f"stereo pair {a}-{b} pairs a camera with itself")
            if owner[a] != owner[b]:
                raise InputError(f"stereo pair {a}-{b} joins cameras of different subjects "
                                 f"({owner[a]}, {owner[b]})", hint="pair only cameras that film the same person")
        subject_names = [s.name for s in self.subjects]
        if len(set(subject_names)) != len(subject_names):
            raise InputError("subject names must be unique")
        for c in self.cameras:
            if c.subject not in subject_names:
                raise InputError(f"camera {c.name} belongs to unknown subject {c.subject!r}")
        for s in self.subjects:  # a subject's camera list and the cameras' owners must agree
            for cam in s.cameras:
                if cam not in owner:
                    raise InputError(f"subject {s.name} lists camera {cam!r}, which is not in the rig",
                                     hint=f"cameras are {names}")
                if owner[cam] != s.name:
                    raise InputError(f"subject {s.name} lists camera {cam!r}, which belongs to {owner[cam]}",
                                     hint="list each camera under the subject it films")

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
                   pairs=[tuple(p) for p in d.get("pairs", [])], fps=str(d.get("fps", THESIS_RATE)),
                   drop_frame=bool(d.get("drop_frame", True)), audio_rate_hz=int(d.get("audio_rate_hz", 16000)))


def is_ntsc(rate: Fraction) -> bool:
    """Whether a rate is an NTSC n·1000/1001 rate (drop-frame timecode: capture.rates.drop_frame_default)."""
    return rate.denominator == NTSC_DENOMINATOR


def custom_rig(subjects: dict[str, list[str]], pairs: list[tuple[str, str]] | None = None, fps: str = THESIS_RATE,
               width: int = 720, height: int = 1280) -> Rig:
    """Any rig: subjects with 1..n cameras each; pairs default to neighbours in each subject's camera list."""
    rig = Rig(fps=rate_name(_parse_rate(fps)))
    rig.drop_frame = drop_frame_default(rig.frame_rate)
    positions = {1: ("centre",), 2: ("left", "right"), 3: ("left", "centre", "right")}
    for i, (name, cams) in enumerate(subjects.items()):
        if not cams:
            raise InputError(f"subject {name!r} has no cameras", hint="use --subject NAME=CAM[,CAM...]")
        rig.subjects.append(Subject(name=name, cameras=list(cams), audio_channel=i))
        pos = positions.get(len(cams), ("centre",) * len(cams))
        rig.cameras += [CameraSpec(name=c, subject=name, position=p, width=width, height=height)
                        for c, p in zip(cams, pos)]
        if pairs is None:
            rig.pairs += list(zip(cams[:-1], cams[1:]))
    if pairs is not None:
        rig.pairs = [tuple(p) for p in pairs]
    rig.validate()
    return rig


def load_rig_file(path: str) -> Rig:
    """A rig from a TOML file: fps, [[subjects]] name + cameras, optional pairs = [["a", "b"], ...]."""
    import tomllib
    from pathlib import Path

    try:
        d = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"cannot read the rig file ({e.strerror})", path=path) from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"the rig file is not valid TOML ({e})", path=path) from None
    d = d.get("rig", d)
    try:
        subjects = {str(s["name"]): [str(c) for c in s["cameras"]] for s in d["subjects"]}
        pairs = [(str(a), str(b)) for a, b in d["pairs"]] if "pairs" in d else None
    except (KeyError, TypeError, ValueError):
        raise InputError("the rig file needs [[subjects]] tables with name and cameras", path=path,
                         hint='e.g. fps = "25"  [[subjects]] name = "S1" cameras = ["cam"]') from None
    try:
        return custom_rig(subjects, pairs, fps=str(d.get("fps", THESIS_RATE)))
    except InputError as e:  # a rate outside the table, a camera named twice, a pair across subjects ...
        if e.path is not None:
            raise
        raise InputError(str(e), path=path) from None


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
