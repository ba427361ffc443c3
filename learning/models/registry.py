"""The model kinds the CLI and GUI offer: what each reads and predicts, its thesis sizes, how to build it."""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import nn

from geometry.errors import InputError
from learning.models.blstm import BLSTMRegressor
from learning.models.cvae import CVAE
from learning.models.joint import ForkedJoint
from learning.windows import StreamSel

ROT = StreamSel("pose", (0, 1, 2))          # nod, yaw, roll (deg)
POSE6 = StreamSel("pose", None)             # + tx, ty, tz (mm)
PCA = StreamSel("pca", None)


@dataclass(frozen=True)
class ModelKind:
    """One trainable model: data selection, architecture, defaults (thesis section in `section`)."""

    name: str
    arch: str                               # "blstm" | "cvae" | "joint"
    role: str                               # which utterances: speaker or listener head motion
    per_subject: bool                       # one model per subject (else both subjects in one model)
    features: tuple[str, ...]               # allowed input streams, first = default
    targets: tuple[StreamSel, ...]
    hidden: tuple[int, ...]
    optimizer: str = "rmsprop"
    schedule: str = "early"                 # "early" stopping, or "thesis" reload-best-and-divide-lr
    section: str = ""
    extra: dict = field(default_factory=dict)


KINDS: dict[str, ModelKind] = {k.name: k for k in [
    ModelKind("blstm", "blstm", "speaker", True, ("logfbank", "phones"), (ROT,), (32, 32, 32),
              schedule="thesis", section="§6.4-6.5"),
    ModelKind("cvae", "cvae", "speaker", False, ("logfbank", "phones"), (POSE6,), (128, 64, 32),
              section="§5.5.3, §6.6", extra={"latent": 6}),
    ModelKind("listener-blstm", "blstm", "listener", True, ("logfbank",), (ROT,), (32, 32, 32),
              section="§7.3"),
    ModelKind("listener-cvae", "cvae", "listener", False, ("logfbank",), (POSE6,), (128, 64, 32),
              section="§7.4", extra={"latent": 6}),
    ModelKind("audio-pca", "blstm", "speaker", True, ("logfbank",), (PCA,), (256, 128, 64), section="§8.3"),
    ModelKind("phone-pca", "blstm", "speaker", True, ("phones",), (PCA,), (256, 128, 64), section="§8.4"),
    ModelKind("pca-pose", "blstm", "speaker", True, ("pca",), (ROT,), (32, 32, 32), section="§8.5"),
    ModelKind("joint", "joint", "speaker", True, ("logfbank", "phones"), (PCA, POSE6),
              (256, 128, 96, 64, 32), optimizer="adam", section="§8.6", extra={"fork": [32, 32]}),
]}


def kind(name: str) -> ModelKind:
    """Look a model kind up by name (InputError listing the choices)."""
    if name not in KINDS:
        raise InputError(f"unknown model '{name}'", hint=f"choose one of {', '.join(KINDS)}")
    return KINDS[name]


def build(config: dict, in_dim: int, out_dims: list[int]) -> nn.Module:
    """Instantiate the network a run config describes (in_dim inputs, target widths per target stream)."""
    k = kind(config["model"])
    hidden = list(config.get("hidden") or k.hidden)
    drop = float(config.get("dropout", 0.5))
    if k.arch == "blstm":
        return BLSTMRegressor(in_dim, sum(out_dims), hidden, drop)
    if k.arch == "cvae":
        return CVAE(in_dim, sum(out_dims), hidden, list(config.get("decoder") or hidden),
                    int(config.get("latent", k.extra["latent"])), drop)
    return ForkedJoint(in_dim, out_dims[0], out_dims[1], hidden, list(config.get("fork") or k.extra["fork"]),
                       drop)
