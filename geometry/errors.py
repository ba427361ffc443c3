"""The one exception type for input a user can fix; every layer raises it, the CLI and GUI show it."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input a user can fix: the message names the file (if any) and what to do about it."""

    def __init__(self, message: str, *, path: str | None = None, hint: str | None = None) -> None:
        self.path = str(path) if path is not None else None
        self.hint = hint
        text = f"{self.path}: {message}" if self.path else message
        if hint:
            text = f"{text} ({hint})"
        super().__init__(text)
