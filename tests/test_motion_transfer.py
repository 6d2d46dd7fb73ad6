"""pi_motion: exact weight transfer from the decoder, numpy stepper == torch, noise only in training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dpaftg_ctrl.policies.motion import MotionPolicyNet, MotionStepper
from dpaftg_ctrl.policies.vqvae import GruDecoder


@pytest.fixture
def decoder() -> GruDecoder:
    torch.manual_seed(0)
    return GruDecoder(latent_dim=6, hidden=32, action_dim=9, force_dim=6, head_hidden=24).eval()


def test_right_after_transfer_motion_reproduces_the_decoder_exactly(decoder):
    motion = MotionPolicyNet.from_decoder(decoder, fast_dim=20, noise_std=[0.5] * 20).eval()
    z = torch.randn(5, 6)
    fast = 10 * torch.randn(5, 12, 20)  # large sensor inputs: their weights are zero, so no effect
    with torch.no_grad():
        a_dec, _ = decoder(z, 12)
        a_mot, _ = motion(z[:, None].expand(-1, 12, -1), fast)
    assert torch.equal(a_mot, a_dec)
    assert torch.count_nonzero(motion.gru.weight_ih_l0[:, 6:]) == 0
    assert not hasattr(motion, "force_head")  # the force head is dropped


def test_transfer_refuses_a_decoder_of_another_size(decoder):
    motion = MotionPolicyNet(4, 3, 32, 9, 24)
    with pytest.raises(ValueError, match="does not fit"):
        motion.transfer_from(decoder)


def test_numpy_stepper_matches_the_torch_sequence_one_tick_at_a_time(decoder):
    motion = MotionPolicyNet.from_decoder(decoder, fast_dim=20)
    with torch.no_grad():
        motion.gru.weight_ih_l0[:, 6:].normal_(0, 0.3)  # as after fine-tuning
    motion.eval()
    z = torch.randn(1, 6)
    fast = torch.randn(1, 24, 20)
    with torch.no_grad():
        ref, h_ref = motion(z[:, None].expand(-1, 24, -1), fast)
    stepper = MotionStepper(motion)
    stepper.start_plan(z[0].numpy(), reset_hidden=True)
    out = np.stack([stepper.step(fast[0, i].double().numpy()) for i in range(24)])
    np.testing.assert_allclose(out, ref[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(stepper.h, h_ref[0].numpy(), atol=1e-5)


def test_gru_sequence_equals_repeated_single_steps(decoder):
    motion = MotionPolicyNet.from_decoder(decoder, fast_dim=4).eval()
    z, fast = torch.randn(2, 10, 6), torch.randn(2, 10, 4)
    with torch.no_grad():
        seq, _ = motion(z, fast)
        h = motion.initial_state(z[:, 0])
        steps = []
        for i in range(10):
            a, h = motion(z[:, i:i + 1], fast[:, i:i + 1], h)
            steps.append(a[:, 0])
    assert torch.allclose(torch.stack(steps, 1), seq, atol=1e-6)


def test_noise_injection_is_on_in_training_and_off_in_eval(decoder):
    motion = MotionPolicyNet.from_decoder(decoder, fast_dim=4, noise_std=[0.5] * 4)
    with torch.no_grad():
        motion.gru.weight_ih_l0[:, 6:].fill_(0.2)
    z, fast = torch.randn(3, 12, 6), torch.randn(3, 12, 4)
    motion.train()
    with torch.no_grad():
        a1, _ = motion(z, fast)
        a2, _ = motion(z, fast)
    assert not torch.allclose(a1, a2)
    motion.eval()
    with torch.no_grad():
        e1, _ = motion(z, fast)
        e2, _ = motion(z, fast)
        motion.noise_std.zero_()
        motion.train()
        clean, _ = motion(z, fast)
    assert torch.equal(e1, e2) and torch.allclose(e1, clean)
