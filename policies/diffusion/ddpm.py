"""Ancestral DDPM sampling (Ho et al. 2020) over all steps of the schedule.

One reverse step is the paper's update z^(i-1) = alpha_i (z^(i) - gamma_i eps) + sigma_i w, written through
the predicted clean sample (as diffusers does) so that the clean estimate can be clipped.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from dpaftg_ctrl.policies.diffusion.schedule import NoiseSchedule

__all__ = ["ddpm_sample"]

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def ddpm_sample(eps_fn: EpsFn, schedule: NoiseSchedule, x: torch.Tensor, *, clip: float | None = None,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """Denoise ``x`` (pure noise, any shape with batch first) through every step, newest step first."""
    abar = schedule.alphas_cumprod.to(x.device)
    betas = schedule.betas.to(x.device)
    for t in range(schedule.steps - 1, -1, -1):
        step = torch.full((x.shape[0],), t, device=x.device, dtype=torch.long)
        eps = eps_fn(x, step).double()
        a_t = abar[t]
        a_prev = abar[t - 1] if t > 0 else torch.ones((), dtype=torch.float64, device=x.device)
        x0 = (x.double() - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        if clip is not None:
            x0 = x0.clamp(-clip, clip)
        # posterior q(x_{t-1} | x_t, x0) mean and variance
        coef0 = a_prev.sqrt() * betas[t] / (1 - a_t)
        coeft = (1 - betas[t]).sqrt() * (1 - a_prev) / (1 - a_t)
        mean = coef0 * x0 + coeft * x.double()
        if t > 0:
            var = (1 - a_prev) / (1 - a_t) * betas[t]
            noise = torch.randn(x.shape, generator=generator, device=x.device, dtype=torch.float64)
            mean = mean + var.clamp(min=1e-20).sqrt() * noise
        x = mean.to(x.dtype)
    return x
