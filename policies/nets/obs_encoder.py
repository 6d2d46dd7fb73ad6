"""The planner's slow-context encoder: cameras, force history (1D-CNN), joint configuration.

Shared by DPA-FTG's task planner and the diffusion-policy baselines. The camera backbone is either the paper's
ResNet-18-GN (``resnet18_gn``; with a weights file it is loaded and frozen, and its features can be computed
once per frame for a whole training run, ``image_features``) or the compact spatial-softmax ``keypoints`` CNN
that trains end to end on a CPU. In training mode the images are shifted by up to ``image_shift`` pixels
(replicate padding, then a random crop), the augmentation Diffusion Policy uses against over-fitting a few
dozen demonstrations to exact pixel positions.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from dpaftg_ctrl.policies.nets.force_cnn import ForceHistoryCNN
from dpaftg_ctrl.policies.nets.keypoint_cnn import KeypointCNN
from dpaftg_ctrl.policies.nets.resnet18_gn import ResNet18GN, load_resnet_weights

__all__ = ["SlowObsEncoder", "random_shift"]


def random_shift(images: torch.Tensor, pad: int) -> torch.Tensor:
    """(B, C, 3, h, w) -> the same images each shifted by up to ``pad`` pixels (one shift per sample)."""
    b, c, ch, h, w = images.shape
    x = images.reshape(b, c * ch, h, w).float()
    x = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    dy = torch.randint(0, 2 * pad + 1, (b,))
    dx = torch.randint(0, 2 * pad + 1, (b,))
    rows = (dy[:, None] + torch.arange(h)[None, :])[:, None, :, None].expand(b, c * ch, h, w + 2 * pad)
    x = x.gather(2, rows.to(x.device))
    cols = (dx[:, None] + torch.arange(w)[None, :])[:, None, None, :].expand(b, c * ch, h, w)
    x = x.gather(3, cols.to(x.device))
    return x.reshape(b, c, ch, h, w).to(images.dtype)


class SlowObsEncoder(nn.Module):
    """(images (B, C, 3, h, w) uint8, force history (B, T_h, 6S), q (B, A)) -> (B, out_dim)."""

    def __init__(self, cameras: int, force_dim: int, q_dim: int, *, image_feature_dim: int = 64,
                 force_feature_dim: int = 32, force_channels: int = 32, groups: int = 8, shared: bool = True,
                 weights: Path | None = None, backbone: str = "resnet18_gn",
                 image_size: tuple[int, int] = (96, 96), keypoints: int = 32, keypoint_channels: int = 32,
                 image_shift: int = 0, joint_history: bool = False) -> None:
        super().__init__()
        self.cameras, self.shared = cameras, shared
        self.frozen = weights is not None
        self.image_shift = image_shift
        n_nets = 0 if cameras == 0 else (1 if shared else cameras)
        nets: list[nn.Module]
        if backbone == "resnet18_gn":
            nets = [ResNet18GN(groups) for _ in range(n_nets)]
            feat_dim = ResNet18GN.out_dim
        elif backbone == "keypoints":
            if weights is not None:
                raise ValueError("image_encoder_weights are ResNet-18 weights; the keypoint encoder has none")
            nets = [KeypointCNN(image_size, keypoint_channels, keypoints, groups) for _ in range(n_nets)]
            feat_dim = 2 * keypoints
        else:
            raise ValueError(f"unknown image backbone '{backbone}' (resnet18_gn or keypoints)")
        self.backbones = nn.ModuleList(nets)
        if weights is not None:
            for net in self.backbones:
                load_resnet_weights(net, weights)
                net.requires_grad_(False)
        self.image_proj = nn.ModuleList([nn.Linear(feat_dim, image_feature_dim) for _ in range(cameras)])
        self.force_dim = force_dim
        # joint_history: the 1D-CNN reads the joint history beside the force history (the paper's o_slow holds
        # q_{t-T_h:t}); without it the planner sees only the current q, and nothing tells it how the arms move
        self.joint_history = joint_history
        hist_dim = force_dim + (q_dim if joint_history else 0)
        self.force_net = ForceHistoryCNN(hist_dim, force_feature_dim, force_channels) if hist_dim else None
        self.out_dim = cameras * image_feature_dim + (force_feature_dim if hist_dim else 0) + q_dim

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
                image_feats: torch.Tensor | None = None, q_hist: torch.Tensor | None = None) -> torch.Tensor:
        """``q`` (B, A) the current joints; ``q_hist`` (B, T_h, A) needed when the encoder reads the joint history."""
        parts: list[torch.Tensor] = []
        if self.cameras:
            if image_feats is None:
                assert images is not None
                if self.training and self.image_shift and not self.frozen:
                    images = random_shift(images, self.image_shift)
                if self.frozen:
                    with torch.no_grad():
                        image_feats = self.image_features(images)
                else:
                    image_feats = self.image_features(images)
            parts += [proj(image_feats[:, i]) for i, proj in enumerate(self.image_proj)]
        if self.force_net is not None:
            if self.joint_history:
                if q_hist is None:
                    raise ValueError("this encoder reads the joint history: pass q_hist")
                force_hist = torch.cat([force_hist, q_hist], dim=-1) if self.force_dim else q_hist
            parts.append(self.force_net(force_hist))
        parts.append(q)
        return torch.cat(parts, dim=1)
