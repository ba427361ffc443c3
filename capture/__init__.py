"""Layer 2: the project on disk (project.toml, store.h5, edit journal), media, timecode, the demo rig."""

from geometry.errors import InputError

__all__ = ["InputError"]
