"""The synthetic demo rig: a generated dyadic capture session with complete ground truth."""

from capture.synthetic.generate import generate

__all__ = ["generate"]
