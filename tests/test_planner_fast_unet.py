"""The planner's single-latent numpy U-Net equals the torch reference it is built from."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dpaftg_ctrl.policies.diffusion import NoiseSchedule, ddpm_sample
from dpaftg_ctrl.policies.nets.unet1d import ConditionalUnet1D
from dpaftg_ctrl.policies.nets.unet1d_fast import SingleLatentUnet, max_abs_difference


@pytest.mark.parametrize("channels", [(64, 128), (32,), (16, 32, 64)])
def test_every_denoising_step_matches_the_reference(channels: tuple[int, ...]) -> None:
    torch.manual_seed(0)
    unet = ConditionalUnet1D(16, 40, channels, kernel_size=5 if len(channels) == 1 else 3).eval()
    with torch.no_grad():  # trained weights are not near zero: make the residual paths matter
        for p in unet.parameters():
            p.add_(0.2 * torch.randn_like(p))
    fast = SingleLatentUnet(unet, 20)
    cond, x = torch.randn(8, 40), torch.randn(8, 1, 16)
    for step in (0, 7, 19):
        assert max_abs_difference(unet, fast, cond, x, step) < 1e-4


def test_a_whole_ddpm_plan_draws_the_same_latents() -> None:
    torch.manual_seed(1)
    unet = ConditionalUnet1D(16, 24, (64, 128)).eval()
    schedule = NoiseSchedule(20, "squaredcos_cap_v2")
    cond = torch.randn(8, 24)
    x = torch.randn(8, 1, 16)
    with torch.no_grad():
        ref = ddpm_sample(lambda z, s: unet(z, s, cond), schedule, x.clone(), clip=3.0,
                          generator=torch.Generator().manual_seed(5))
    fast = SingleLatentUnet(unet, 20)
    fast.prepare(cond.double().numpy())
    out = ddpm_sample(fast.eps_fn(), schedule, x.clone(), clip=3.0, generator=torch.Generator().manual_seed(5))
    np.testing.assert_allclose(out.numpy(), ref.numpy(), atol=1e-4)


def test_the_shipped_policy_plans_the_same_skill_with_either_unet() -> None:
    """The run-time path against the reference on the shipped checkpoint, same seed, several observations."""
    from dpaftg_ctrl.config import load_cell_config
    from dpaftg_ctrl.policy_registry import load_policy

    cell = load_cell_config("configs/cells/sim_pair.yaml")
    fast = load_policy("dpaftg", cell)
    ref = load_policy("dpaftg", cell, fast_planner=False)
    assert fast._fast_unet is not None and ref._fast_unet is None
    planner = fast.model.planner
    rng = np.random.default_rng(0)
    T = fast.cfg.data.history_steps
    for _ in range(3):
        images = torch.from_numpy(rng.integers(0, 255, (1, len(fast.spec.camera_order), 3, 64, 64), dtype=np.uint8))
        with torch.inference_mode():
            cond = planner.condition(images, torch.randn(1, T, 6), torch.randn(1, T, 14)).expand(8, -1)
            a = planner.sample(cond, generator=torch.Generator().manual_seed(3))
            fast._fast_unet.prepare(cond.double().numpy())
            b = planner.sample(cond, generator=torch.Generator().manual_seed(3), eps_fn=fast._fast_unet.eps_fn())
        np.testing.assert_allclose(b.numpy(), a.numpy(), atol=1e-4)
    with pytest.raises(ValueError, match="fast_planner"):
        load_policy("dpaftg", cell, fast_planner="yes")
