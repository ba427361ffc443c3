"""Stacked bidirectional LSTM regressor: per-step features -> per-step targets, any sequence length."""

from __future__ import annotations

import torch
from torch import nn


class BLSTMStack(nn.Module):
    """Bidirectional LSTM layers of the given sizes (per direction), dropout between layers."""

    def __init__(self, in_dim: int, hidden: list[int], dropout: float = 0.5) -> None:
        super().__init__()
        dims = [in_dim] + [2 * h for h in hidden[:-1]]
        self.layers = nn.ModuleList(nn.LSTM(d, h, batch_first=True, bidirectional=True)
                                    for d, h in zip(dims, hidden, strict=True))
        self.drop = nn.Dropout(dropout)
        self.out_dim = 2 * hidden[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, in_dim) -> (B, T, 2·hidden[-1]); no dropout on the input or the last layer's output."""
        for i, layer in enumerate(self.layers):
            if i:
                x = self.drop(x)
            x, _ = layer(x)
        return x

    def final_state(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, in_dim) -> (B, 2·hidden[-1]): last layer's final forward and backward hidden states."""
        for i, layer in enumerate(self.layers):
            if i:
                x = self.drop(x)
            x, (h, _) = layer(x)
        return torch.cat([h[0], h[1]], dim=-1)


class BLSTMRegressor(nn.Module):
    """A BLSTM stack with a linear head to the target width at every step (thesis default 3 × 32)."""

    def __init__(self, in_dim: int, out_dim: int, hidden: list[int] | None = None, dropout: float = 0.5) -> None:
        super().__init__()
        self.stack = BLSTMStack(in_dim, hidden or [32, 32, 32], dropout)
        self.head = nn.Linear(self.stack.out_dim, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, in_dim) -> (B, T, out_dim), standardised units."""
        return self.head(self.stack(x))
