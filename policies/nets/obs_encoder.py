"""The planner's slow-context encoder: cameras (ResNet-18-GN), force history (1D-CNN), joint configuration.

Shared by DPA-FTG's task planner and the diffusion-policy baselines. With a weights file the ResNet is loaded
and frozen, and its features can be computed once per frame for a whole training run (``image_features``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from dpaftg_ctrl.policies.nets.force_cnn import ForceHistoryCNN
from dpaftg_ctrl.policies.nets.resnet18_gn import ResNet18GN, load_resnet_weights

__all__ = ["SlowObsEncoder"]


class SlowObsEncoder(nn.Module):
    """(images (B, C, 3, h, w) uint8, force history (B, T_h, 6S), q (B, A)) -> (B, out_dim)."""

    def __init__(self, cameras: int, force_dim: int, q_dim: int, *, image_feature_dim: int = 64,
                 force_feature_dim: int = 32, force_channels: int = 32, groups: int = 8, shared: bool = True,
                 weights: Path | None = None) -> None:
        super().__init__()
        self.cameras, self.shared = cameras, shared
        self.frozen = weights is not None
        n_nets = 0 if cameras == 0 else (1 if shared else cameras)
        self.backbones = nn.ModuleList([ResNet18GN(groups) for _ in range(n_nets)])
        if weights is not None:
            for net in self.backbones:
                load_resnet_weights(net, weights)
                net.requires_grad_(False)
        self.image_proj = nn.ModuleList([nn.Linear(ResNet18GN.out_dim, image_feature_dim) for _ in range(cameras)])
        self.force_dim = force_dim
        self.force_net = ForceHistoryCNN(force_dim, force_feature_dim, force_channels) if force_dim else None
        self.out_dim = cameras * image_feature_dim + (force_feature_dim if force_dim else 0) + q_dim

    def train(self, mode: bool = True) -> SlowObsEncoder:
        super().train(mode)
        if self.frozen:
            self.backbones.eval()
        return self

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """(B, C, 3, h, w) -> (B, C, 512) backbone features."""
        b, c = images.shape[:2]
        if self.shared:
            return self.backbones[0](images.reshape(b * c, *images.shape[2:])).reshape(b, c, -1)
        return torch.stack([net(images[:, i]) for i, net in enumerate(self.backbones)], dim=1)

    def forward(self, images: torch.Tensor | None, force_hist: torch.Tensor, q: torch.Tensor,
                image_feats: torch.Tensor | None = None) -> torch.Tensor:
        parts: list[torch.Tensor] = []
        if self.cameras:
            if image_feats is None:
                assert images is not None
                if self.frozen:
                    with torch.no_grad():
                        image_feats = self.image_features(images)
                else:
                    image_feats = self.image_features(images)
            parts += [proj(image_feats[:, i]) for i, proj in enumerate(self.image_proj)]
        if self.force_net is not None:
            parts.append(self.force_net(force_hist))
        parts.append(q)
        return torch.cat(parts, dim=1)
