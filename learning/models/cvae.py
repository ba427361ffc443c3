"""Conditional VAE over sequences: BLSTM encoder of [motion, speech] -> one latent per window; BLSTM decoder of
[z repeated over the window, speech] -> motion. Sampling z ~ N(0, I) gives many trajectories per utterance."""

from __future__ import annotations

import torch
from torch import nn

from learning.models.blstm import BLSTMStack


class CVAE(nn.Module):
    """Encoder 128-64-32 -> latent 6 -> decoder 128-64-32 (per direction), conditioned on speech every step."""

    def __init__(self, in_dim: int, out_dim: int, enc: list[int] | None = None, dec: list[int] | None = None,
                 latent: int = 6, dropout: float = 0.5) -> None:
        super().__init__()
        self.latent = latent
        self.encoder = BLSTMStack(in_dim + out_dim, enc or [128, 64, 32], dropout)
        self.to_mu = nn.Linear(self.encoder.out_dim, latent)
        self.to_logvar = nn.Linear(self.encoder.out_dim, latent)
        self.decoder = BLSTMStack(in_dim + latent, dec or [128, 64, 32], dropout)
        self.head = nn.Linear(self.decoder.out_dim, out_dim)

    def encode(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(speech, motion) windows -> (mu, logvar), each (B, latent)."""
        h = self.encoder.final_state(torch.cat([y, x], dim=-1))
        return self.to_mu(h), self.to_logvar(h)

    def decode(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Speech (B, T, in_dim) and one latent per sequence (B, latent) -> motion (B, T, out_dim)."""
        zr = z[:, None, :].expand(-1, x.shape[1], -1)
        return self.head(self.decoder(torch.cat([zr, x], dim=-1)))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Training pass: reconstruction (z sampled in train mode, z = mu in eval mode), mu, logvar."""
        mu, logvar = self.encode(x, y)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if self.training else mu
        return self.decode(x, z), mu, logvar

    @torch.no_grad()
    def sample(self, x: torch.Tensor, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """n trajectories for one speech sequence (T, in_dim) -> (n, T, out_dim), z ~ N(0, I)."""
        z = torch.randn(n, self.latent, generator=generator)
        return self.decode(x[None].expand(n, -1, -1), z)


def kl_per_dim(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, σ²) || N(0, 1)) of each latent dimension, per sequence (B, latent)."""
    return -0.5 * (1 + logvar - mu.pow(2) - logvar.exp())


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, σ²) || N(0, I)) summed over the latent, per sequence (B,)."""
    return kl_per_dim(mu, logvar).sum(dim=-1)
