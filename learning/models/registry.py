"""The one list of model kinds: what each reads and predicts, its thesis sizes, how to build it.

The CLI's --model choices, the GUI's model list and training all read KINDS; importing this module does not
load torch (the networks are imported when one is built).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from geometry.errors import InputError
from learning.streams import StreamSel

if TYPE_CHECKING:
    from torch import nn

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
    title: str = ""                         # one line for menus and tooltips
    defaults: dict = field(default_factory=dict)   # training options this kind sets unlike learning.train.DEFAULTS

    @property
    def label(self) -> str:
        """'§6.4-6.5 speaker BLSTM 3×32': thesis section and title."""
        return f"{self.section} {self.title}".strip()


# Against posterior collapse (docs/models.md): KL annealed over 10 epochs, 1 free nat per latent dimension, and
# the checkpoint chosen after the warm-up by the energy score of 8 prior samples per validation window.
CVAE_TRAINING = {"val_samples": 8, "kl_free_bits": 1.0, "kl_warmup_epochs": 10}

KINDS: dict[str, ModelKind] = {k.name: k for k in [
    ModelKind("blstm", "blstm", "speaker", True, ("logfbank", "phones"), (ROT,), (32, 32, 32),
              schedule="thesis", section="§6.4-6.5", title="speaker BLSTM 3×32"),
    ModelKind("cvae", "cvae", "speaker", False, ("logfbank", "phones"), (POSE6,), (128, 64, 32),
              section="§5.5.3, §6.6", extra={"latent": 6}, title="CVAE 128-64-32, latent 6",
              defaults=CVAE_TRAINING),
    ModelKind("listener-blstm", "blstm", "listener", True, ("logfbank",), (ROT,), (32, 32, 32),
              section="§7.3", title="listener BLSTM"),
    ModelKind("listener-cvae", "cvae", "listener", False, ("logfbank",), (POSE6,), (128, 64, 32),
              section="§7.4", extra={"latent": 6}, title="listener CVAE",
              defaults=CVAE_TRAINING),
    ModelKind("audio-pca", "blstm", "speaker", True, ("logfbank",), (PCA,), (256, 128, 64), section="§8.3",
              title="audio → PCA 256-128-64"),
    ModelKind("phone-pca", "blstm", "speaker", True, ("phones",), (PCA,), (256, 128, 64), section="§8.4",
              title="phones → PCA"),
    ModelKind("pca-pose", "blstm", "speaker", True, ("pca",), (ROT,), (32, 32, 32), section="§8.5",
              title="PCA → pose 3×32"),
    ModelKind("joint", "joint", "speaker", True, ("logfbank", "phones"), (PCA, POSE6),
              (256, 128, 96, 64, 32), optimizer="adam", section="§8.6", extra={"fork": [32, 32]},
              title="forked joint model (Adam)"),
]}


def names() -> list[str]:
    """Every model kind's name, in menu order."""
    return list(KINDS)


def kind(name: str) -> ModelKind:
    """Look a model kind up by name (InputError listing the choices)."""
    if name not in KINDS:
        raise InputError(f"unknown model '{name}'", hint=f"choose one of {', '.join(KINDS)}")
    return KINDS[name]


def build(config: dict, in_dim: int, out_dims: list[int]) -> nn.Module:
    """Instantiate the network a run config describes (in_dim inputs, target widths per target stream)."""
    from learning.models.blstm import BLSTMRegressor
    from learning.models.cvae import CVAE
    from learning.models.joint import ForkedJoint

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
