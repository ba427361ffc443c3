"""Reading someone else's .npz safely: no pickles, and one clear line naming the file when it is not one."""

from __future__ import annotations

import zipfile

import numpy as np

from geometry.errors import InputError


def read_npz(path: str, what: str = ".npz") -> dict[str, np.ndarray]:
    """Every array of the .npz at `path` (pickled objects refused); InputError "cannot read as <what>" otherwise."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(f"cannot read as {what} ({e})", path=path) from None


def first_key(arrays: dict[str, np.ndarray], keys: tuple[str, ...], path: str, hint: str) -> str:
    """The first of `keys` the file holds; InputError naming the first key and the file's keys otherwise."""
    for k in keys:
        if k in arrays:
            return k
    raise InputError(f"no '{keys[0]}' array (keys: {', '.join(arrays) or 'none'})", path=path, hint=hint)
