"""pi_motion's loss: the per-step MSE, and the window-mean term that sees a slow drift under a fast oscillation."""

from __future__ import annotations

import torch

from dpaftg_ctrl.policies.training.stages import motion_loss

H = 12


def _target() -> torch.Tensor:
    t = torch.arange(2 * H, dtype=torch.float32)
    oscillation = torch.sin(2 * torch.pi * t / 6)  # a 10 Hz stroke at 60 Hz
    return (0.2 + oscillation)[None, :, None].repeat(3, 1, 2)  # a slow advance under it


def test_without_drift_weight_the_loss_is_the_per_step_mse():
    target = _target()
    pred = target + 0.3 * torch.randn(target.shape, generator=torch.Generator().manual_seed(0))
    out = motion_loss(pred, target, H, 0.0)
    assert set(out) == {"loss"}
    assert torch.allclose(out["loss"], torch.nn.functional.mse_loss(pred, target))


def test_a_lost_drift_costs_more_than_a_zero_mean_error_of_the_same_size():
    target = _target()
    biased = target - 0.2  # the stroke kept, the advance lost: the chisel stops short
    sign = (-1.0) ** torch.arange(2 * H, dtype=torch.float32)
    jittered = target + 0.2 * sign[None, :, None]  # as large per step, but it goes nowhere
    lost, jitter = motion_loss(biased, target, H, 10.0), motion_loss(jittered, target, H, 10.0)
    assert torch.allclose(lost["step"], jitter["step"])
    assert torch.allclose(lost["drift"], torch.tensor(0.04)) and torch.allclose(jitter["drift"], torch.tensor(0.0))
    assert lost["loss"] > 5 * jitter["loss"]


def test_each_plan_window_of_a_sequence_is_averaged_on_its_own():
    target = torch.zeros(1, 2 * H, 1)
    pred = torch.cat([torch.ones(1, H, 1), -torch.ones(1, H, 1)], dim=1)  # two windows that cancel overall
    assert torch.allclose(motion_loss(pred, target, H, 1.0)["drift"], torch.tensor(1.0))
