"""The compact image encoder: spatial-softmax keypoints, the shift augmentation, and the planner built on it."""

from __future__ import annotations

import pytest
import torch

from dpaftg_ctrl.policies.nets.keypoint_cnn import KeypointCNN, SpatialSoftmax
from dpaftg_ctrl.policies.nets.obs_encoder import SlowObsEncoder, random_shift


def test_spatial_softmax_returns_the_peak_coordinates() -> None:
    ss = SpatialSoftmax(5, 7, temperature=0.01)
    maps = torch.zeros(1, 2, 5, 7)
    maps[0, 0, 0, 6] = 10.0  # top right
    maps[0, 1, 4, 0] = 10.0  # bottom left
    xy = ss(maps).reshape(2, 2)
    assert torch.allclose(xy[0], torch.tensor([1.0, -1.0]), atol=1e-4)
    assert torch.allclose(xy[1], torch.tensor([-1.0, 1.0]), atol=1e-4)


def test_keypoint_cnn_moves_its_keypoints_with_the_image() -> None:
    torch.manual_seed(0)
    net = KeypointCNN((32, 32), channels=8, keypoints=4, groups=4).eval()
    img = torch.zeros(1, 3, 32, 32, dtype=torch.uint8)
    img[..., 4:10, 4:10] = 255
    moved = torch.roll(img, shifts=(16, 16), dims=(2, 3))
    a, b = net(img).reshape(4, 2), net(moved).reshape(4, 2)
    assert a.shape == (4, 2) and torch.all(a.abs() <= 1.0)
    assert (b - a).abs().mean() > 0.05  # the features follow the bright square


@pytest.mark.parametrize("size", [(12, 16), (30, 32), (64, 64), (17, 9)])
def test_keypoint_cnn_takes_any_image_size(size: tuple[int, int]) -> None:
    assert KeypointCNN(size, channels=8, keypoints=3, groups=4)(torch.zeros(2, 3, *size)).shape == (2, 6)
    with pytest.raises(ValueError, match="at least 8x8"):
        KeypointCNN((6, 32))


def test_random_shift_is_a_translation_within_the_pad() -> None:
    torch.manual_seed(1)
    img = torch.arange(2 * 1 * 3 * 8 * 8, dtype=torch.float32).reshape(2, 1, 3, 8, 8)
    out = random_shift(img, 2)
    assert out.shape == img.shape
    assert torch.equal(random_shift(img, 0), img)
    # every output pixel is an input pixel of the same channel, at most 2 rows and 2 columns away
    for b in range(2):
        found = False
        for dy in range(-2, 3):
            for dx in range(-2, 3):
                pad = torch.nn.functional.pad(img[b, 0], (2, 2, 2, 2), mode="replicate")
                crop = pad[:, 2 + dy:10 + dy, 2 + dx:10 + dx]
                found |= torch.equal(crop, out[b, 0])
        assert found


def test_encoder_augments_only_in_training_mode() -> None:
    torch.manual_seed(2)
    enc = SlowObsEncoder(2, 6, 3, backbone="keypoints", image_size=(16, 16), keypoints=4, keypoint_channels=8,
                         groups=4, image_shift=3)
    images = torch.randint(0, 255, (4, 2, 3, 16, 16), dtype=torch.uint8)
    f, q = torch.zeros(4, 5, 6), torch.zeros(4, 3)
    enc.eval()
    assert torch.equal(enc(images, f, q), enc(images, f, q))
    enc.train()
    assert not torch.equal(enc(images, f, q), enc(images, f, q))
    with pytest.raises(ValueError, match="ResNet-18 weights"):
        SlowObsEncoder(1, 0, 0, backbone="keypoints", weights="x.safetensors", image_size=(16, 16))  # type: ignore[arg-type]
