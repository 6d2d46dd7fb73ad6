"""A compact image encoder that trains end to end on a CPU: four convolutions, then spatial-softmax keypoints.

The planner's images are small (64x64 by default) and the scenes vary in few ways (which sheet, where its
edges are, which edges have lifted, where the tools are), so the encoder's job is "where is each feature",
which a spatial softmax answers directly: each of the last layer's channels becomes the expected (x, y) of its
activation map (Levine et al. 2016; robomimic and Diffusion Policy use the same head on a ResNet). A ResNet-18
has ~11 M parameters and costs ~30 ms per 96x96 image on this CPU; this has ~15 k and costs ~0.6 ms per
64x64 image, forward and backward.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["KeypointCNN", "SpatialSoftmax"]


class SpatialSoftmax(nn.Module):
    """(B, C, H, W) feature maps -> (B, 2 C) expected image coordinates in [-1, 1] per channel."""

    def __init__(self, height: int, width: int, temperature: float = 1.0) -> None:
        super().__init__()
        ys = torch.linspace(-1.0, 1.0, height)
        xs = torch.linspace(-1.0, 1.0, width)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        self.register_buffer("grid", torch.stack([grid_x.reshape(-1), grid_y.reshape(-1)], dim=1),
                             persistent=False)  # (H W, 2)
        self.log_temperature = nn.Parameter(torch.tensor(float(temperature)).log())

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        b, c = maps.shape[:2]
        attention = torch.softmax(maps.reshape(b, c, -1) / self.log_temperature.exp(), dim=-1)
        return (attention @ self.grid).reshape(b, 2 * c)


def _conv(c_in: int, c_out: int, kernel: int, groups: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, kernel, 2, kernel // 2, bias=False), nn.GroupNorm(groups, c_out),
                         nn.ReLU(inplace=True))


class KeypointCNN(nn.Module):
    """uint8 or float images (B, 3, H, W) -> (B, 2 * keypoints) keypoint coordinates.

    Three stride-2 convolutions take the image to about 1/8 of its size; a 1x1 convolution makes one map per
    keypoint. Pixel values are scaled to [-1, 1]; no ImageNet statistics (nothing here was pretrained).
    Every layer is strided and uses ReLU: a full-resolution layer and Mish made it ~25x slower to train
    (17 against 0.6 ms per 64x64 image, forward and backward, one thread).
    """

    def __init__(self, image_size: tuple[int, int], channels: int = 16, keypoints: int = 32,
                 groups: int = 4) -> None:
        super().__init__()
        h, w = image_size
        if min(h, w) < 8:
            raise ValueError(f"the keypoint encoder needs images of at least 8x8 pixels, got {h}x{w}")
        self.features = nn.Sequential(_conv(3, channels, 5, groups), _conv(channels, 2 * channels, 3, groups),
                                      _conv(2 * channels, 2 * channels, 3, groups))
        self.keypoint_maps = nn.Conv2d(2 * channels, keypoints, 1)
        for layer in self.features:  # the maps' size, from the layers themselves
            conv = layer[0]
            (k, _), (s, _), (p, _) = conv.kernel_size, conv.stride, conv.padding
            h, w = (h + 2 * p - k) // s + 1, (w + 2 * p - k) // s + 1
        self.softmax = SpatialSoftmax(h, w)
        self.out_dim = 2 * keypoints

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.float()
        if images.dtype == torch.uint8:
            x = x / 127.5 - 1.0
        return self.softmax(self.keypoint_maps(self.features(x)))
