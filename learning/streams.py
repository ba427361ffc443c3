"""Which corpus stream (and which of its columns) a model reads or predicts; torch-free, so the GUI and CLI
can list the model kinds (learning.models.registry) without loading torch."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StreamSel:
    """A stream of the corpus and the columns of it a model uses (None = all)."""

    stream: str
    columns: tuple[int, ...] | None = None

    def to_dict(self) -> dict:
        """JSON form."""
        return {"stream": self.stream, "columns": list(self.columns) if self.columns is not None else None}

    @staticmethod
    def from_dict(d: dict) -> StreamSel:
        """Inverse of to_dict."""
        cols = d.get("columns")
        return StreamSel(d["stream"], tuple(cols) if cols is not None else None)
