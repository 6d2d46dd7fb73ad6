"""1D-CNN over a force/torque history (the planner's force-trend encoder)."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ForceHistoryCNN"]


class ForceHistoryCNN(nn.Module):
    """(B, T_h, C) normalised history -> (B, out_dim). Two strided convolutions, then a global mean and max."""

    def __init__(self, in_channels: int, out_dim: int, channels: int = 32) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv1d(in_channels, channels, 5, padding=2), nn.Mish(),
            nn.Conv1d(channels, channels, 5, stride=2, padding=2), nn.Mish(),
            nn.Conv1d(channels, channels, 3, stride=2, padding=1), nn.Mish(),
        )
        self.proj = nn.Linear(2 * channels, out_dim)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        x = self.net(history.transpose(1, 2))
        return self.proj(torch.cat([x.mean(dim=2), x.amax(dim=2)], dim=1))
