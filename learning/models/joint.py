"""Forked joint model: a BLSTM trunk (256 tapering to 32) predicts face PCA values; a fork of 2 × 32 BLSTM layers
from the trunk's last layer predicts the 6-DoF head pose. The trunk is pre-trained alone, then both train."""

from __future__ import annotations

import torch
from torch import nn

from learning.models.blstm import BLSTMStack


class ForkedJoint(nn.Module):
    """Outputs [pca (n_pca), pose (n_pose)] concatenated per step."""

    def __init__(self, in_dim: int, n_pca: int, n_pose: int, trunk: list[int] | None = None,
                 fork: list[int] | None = None, dropout: float = 0.5) -> None:
        super().__init__()
        self.n_pca, self.n_pose = n_pca, n_pose
        self.trunk = BLSTMStack(in_dim, trunk or [256, 128, 96, 64, 32], dropout)
        self.pca_head = nn.Linear(self.trunk.out_dim, n_pca)
        self.fork = BLSTMStack(self.trunk.out_dim, fork or [32, 32], dropout)
        self.pose_head = nn.Linear(self.fork.out_dim, n_pose)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, in_dim) -> (B, T, n_pca + n_pose), standardised units."""
        h = self.trunk(x)
        pose = self.pose_head(self.fork(self.drop(h)))
        return torch.cat([self.pca_head(h), pose], dim=-1)

    def pca_route(self) -> list[nn.Module]:
        """The modules of the PCA route (what pre-training trains)."""
        return [self.trunk, self.pca_head]
