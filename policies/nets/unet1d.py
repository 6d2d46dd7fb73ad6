"""Conditional 1D U-Net over a short sequence (Diffusion Policy's ConditionalUnet1D, any sequence length).

The sequence axis is the planning horizon (latents or actions), the channels the per-step vector. Lengths
need not be powers of two: each down-sampling remembers its input length and the matching up-sampling crops
back to it, so a sequence of one latent works as well as a chunk of 16 actions.
"""

from __future__ import annotations

import itertools

import torch
from torch import nn

from dpaftg_ctrl.policies.nets.film import Conv1dBlock, FilmResidualBlock1D, SinusoidalEmbedding

__all__ = ["ConditionalUnet1D"]


class ConditionalUnet1D(nn.Module):
    """eps_theta(x (B, L, D), step (B,), cond (B, C)) -> (B, L, D)."""

    def __init__(self, input_dim: int, cond_dim: int, channels: tuple[int, ...] = (64, 128),
                 kernel_size: int = 3, step_embed_dim: int = 64) -> None:
        super().__init__()
        self.step_embed = nn.Sequential(SinusoidalEmbedding(step_embed_dim),
                                        nn.Linear(step_embed_dim, 4 * step_embed_dim), nn.Mish(),
                                        nn.Linear(4 * step_embed_dim, step_embed_dim))
        film_dim = step_embed_dim + cond_dim
        dims = (input_dim, *channels)
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(itertools.pairwise(dims)):
            last = i == len(channels) - 1
            self.down.append(nn.ModuleList([
                FilmResidualBlock1D(c_in, c_out, film_dim, kernel_size),
                FilmResidualBlock1D(c_out, c_out, film_dim, kernel_size),
                nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, 2, 1)]))
        mid = channels[-1]
        self.mid = nn.ModuleList([FilmResidualBlock1D(mid, mid, film_dim, kernel_size),
                                  FilmResidualBlock1D(mid, mid, film_dim, kernel_size)])
        self.up = nn.ModuleList()
        rev = list(reversed(channels))
        for i, (c_out, c_in) in enumerate(zip(rev[1:], rev[:-1], strict=True)):
            self.up.append(nn.ModuleList([
                FilmResidualBlock1D(2 * c_in, c_out, film_dim, kernel_size),
                FilmResidualBlock1D(c_out, c_out, film_dim, kernel_size),
                nn.ConvTranspose1d(c_out, c_out, 4, 2, 1) if i < len(channels) - 1 else nn.Identity()]))
        self.final = nn.Sequential(Conv1dBlock(channels[0], channels[0], kernel_size),
                                   nn.Conv1d(channels[0], input_dim, 1))

    def forward(self, x: torch.Tensor, step: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        if step.ndim == 0:
            step = step.expand(x.shape[0])
        film = torch.cat([self.step_embed(step), cond], dim=1)
        h = x.transpose(1, 2)
        skips: list[torch.Tensor] = []
        lengths: list[int] = []
        for res1, res2, down in self.down:
            h = res2(res1(h, film), film)
            skips.append(h)
            lengths.append(h.shape[-1])
            h = down(h)
        for block in self.mid:
            h = block(h, film)
        for res1, res2, up in self.up:
            skip = skips.pop()
            h = h[..., :skip.shape[-1]]
            h = res2(res1(torch.cat([h, skip], dim=1), film), film)
            h = up(h)
        h = h[..., :lengths[0]] if lengths else h
        return self.final(h).transpose(1, 2)
