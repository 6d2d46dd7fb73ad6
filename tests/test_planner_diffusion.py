"""Diffusion planner: schedulers exact on an oracle, U-Net shapes, bimodal targets covered (not averaged)."""

from __future__ import annotations

import pytest
import torch

from dpaftg_ctrl.policies.config import PlannerConfig
from dpaftg_ctrl.policies.diffusion import NoiseSchedule, ddim_sample, ddpm_sample
from dpaftg_ctrl.policies.diffusion.ddim import ddim_timesteps
from dpaftg_ctrl.policies.nets.unet1d import ConditionalUnet1D
from dpaftg_ctrl.policies.planner import TaskPlanner


def _oracle(schedule: NoiseSchedule, x0: torch.Tensor):
    abar = schedule.alphas_cumprod

    def eps(x: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        a = abar[step].view(-1, 1, 1).to(x.dtype)
        return (x - a.sqrt() * x0) / (1 - a).sqrt()
    return eps


@pytest.mark.parametrize("kind", ["squaredcos_cap_v2", "linear"])
def test_samplers_recover_the_clean_sample_from_an_exact_noise_oracle(kind):
    sched = NoiseSchedule(100, kind)
    x0 = torch.tensor([[[0.7, -1.2, 0.1]]], dtype=torch.float64).expand(4, 1, 3)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(x0.shape, generator=gen, dtype=torch.float64)
    out = ddim_sample(_oracle(sched, x0), sched, x.clone(), 10)
    assert torch.allclose(out, x0, atol=1e-9)
    out = ddpm_sample(_oracle(sched, x0), sched, x.clone(), generator=gen)
    assert torch.allclose(out, x0, atol=1e-6)


@pytest.mark.parametrize("steps", [8, 16])
def test_ddim_does_not_amplify_a_small_error_of_the_noise_model(steps):
    """Gaussian data N(0.5, 0.3^2), the exact denoiser plus a bias of 1 % of the noise: the samples' mean stays
    within 0.08 of 0.5. Started from the last step of the capped cosine schedule (abar ~ 2e-7), the first clean
    estimate was that bias times ~2000, clipped, and 8 steps landed 0.17 off."""
    sched = NoiseSchedule(100)
    abar = sched.alphas_cumprod
    mu, sd = 0.5, 0.3

    def eps(x: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        a = abar[step].view(-1, 1, 1)
        x0_mean = mu + a.sqrt() * sd ** 2 / (a * sd ** 2 + 1 - a) * (x - a.sqrt() * mu)  # E[x0 | x_t]
        return (x - a.sqrt() * x0_mean) / (1 - a).sqrt() + 0.01

    x = torch.randn(4096, 1, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out = ddim_sample(eps, sched, x, steps, clip=3.0)
    assert abs(float(out.mean()) - mu) < 0.08


def test_add_noise_matches_the_forward_marginal():
    sched = NoiseSchedule(100)
    x0, noise = torch.ones(3, 1, 2), torch.randn(3, 1, 2)
    t = torch.tensor([0, 50, 99])
    xt = sched.add_noise(x0, noise, t)
    a = sched.alphas_cumprod[t].float().view(-1, 1, 1)
    assert torch.allclose(xt, a.sqrt() * x0 + (1 - a).sqrt() * noise)
    assert sched.alphas_cumprod[-1] < 1e-3  # the last step is (almost) pure noise


def test_ddim_timesteps_are_descending_and_bounded():
    ts = ddim_timesteps(100, 8)
    assert ts == [84, 72, 60, 48, 36, 24, 12, 0]
    assert ddim_timesteps(100, 100) == list(range(99, -1, -1))
    with pytest.raises(ValueError):
        ddim_timesteps(10, 11)


@pytest.mark.parametrize("length", [1, 3, 4, 16])
def test_unet_keeps_any_sequence_length(length):
    net = ConditionalUnet1D(5, 7, (16, 32, 64), step_embed_dim=8)
    out = net(torch.randn(2, length, 5), torch.tensor([3, 9]), torch.randn(2, 7))
    assert out.shape == (2, length, 5)


def test_planner_samples_cover_both_modes_of_a_bimodal_target():
    torch.manual_seed(0)
    cfg = PlannerConfig(unet_channels=(32, 64), step_embed_dim=16, force_feature_dim=8, force_channels=8,
                        train_steps=50, ddim_steps=10)
    planner = TaskPlanner(cfg, latent_dim=2, cameras=0, force_dim=6, q_dim=3)
    centre = torch.tensor([1.5, -1.0])
    n = 512
    signs = torch.where(torch.rand(n) < 0.5, 1.0, -1.0)
    targets = (signs[:, None] * centre + 0.05 * torch.randn(n, 2))[:, None, :]
    force, q = torch.zeros(n, 12, 6), torch.zeros(n, 12, 3)  # one context, two valid answers
    opt = torch.optim.AdamW(planner.parameters(), lr=2e-3)
    gen = torch.Generator().manual_seed(1)
    for _ in range(400):
        idx = torch.randint(0, n, (128,), generator=gen)
        loss = planner.loss(planner.condition(None, force[idx], q[idx]), targets[idx], gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    planner.eval()
    with torch.no_grad():
        cond = planner.condition(None, torch.zeros(200, 12, 6), torch.zeros(200, 12, 3))
        for sampler in ("ddim", "ddpm"):
            z = planner.sample(cond, sampler=sampler, generator=torch.Generator().manual_seed(2))[:, 0]
            near_pos = ((z - centre).norm(dim=1) < 0.5).float().mean()
            near_neg = ((z + centre).norm(dim=1) < 0.5).float().mean()
            near_mean = (z.norm(dim=1) < 0.5).float().mean()
            assert near_pos > 0.25 and near_neg > 0.25, (sampler, near_pos, near_neg)
            assert near_mean < 0.05, (sampler, near_mean)


def test_planner_config_refuses_more_ddim_steps_than_training_steps():
    with pytest.raises(ValueError, match="ddim_steps"):
        PlannerConfig(train_steps=10, ddim_steps=20)
