"""DDIM sampling (Song et al. 2021) on a sub-sequence of the training steps; eta = 0 is deterministic."""

from __future__ import annotations

from collections.abc import Callable

import torch

from dpaftg_ctrl.policies.diffusion.schedule import NoiseSchedule

__all__ = ["ddim_sample", "ddim_timesteps"]

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def ddim_timesteps(train_steps: int, steps: int) -> list[int]:
    """Evenly spaced steps ``k * (train_steps // steps)``, newest first, ending at step 0 ("leading" spacing,
    diffusers' default, which Diffusion Policy samples with).

    Not "trailing" (starting from the last training step): the capped squared-cosine schedule's last step has
    abar ~ 2e-7, so the first clean-sample estimate there is the noise model's error times ~2000, clipped; with
    8 deterministic steps the chunk never recovers from it (DP w/ Force, teacher-forced on its own
    demonstrations: R^2 of the executed rows -0.08 trailing, 0.33 leading, 0.47 with DDPM over all 100)."""
    if not 1 <= steps <= train_steps:
        raise ValueError(f"DDIM steps must be in [1, {train_steps}], got {steps}")
    ratio = train_steps // steps
    return [k * ratio for k in range(steps - 1, -1, -1)]


def ddim_sample(eps_fn: EpsFn, schedule: NoiseSchedule, x: torch.Tensor, steps: int, *, eta: float = 0.0,
                clip: float | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
    abar = schedule.alphas_cumprod.to(x.device)
    ts = ddim_timesteps(schedule.steps, steps)
    for i, t in enumerate(ts):
        prev = ts[i + 1] if i + 1 < len(ts) else -1
        step = torch.full((x.shape[0],), t, device=x.device, dtype=torch.long)
        eps = eps_fn(x, step).double()
        a_t = abar[t]
        a_prev = abar[prev] if prev >= 0 else torch.ones((), dtype=torch.float64, device=x.device)
        xd = x.double()
        x0 = (xd - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        if clip is not None:
            x0 = x0.clamp(-clip, clip)
            eps = (xd - a_t.sqrt() * x0) / (1 - a_t).sqrt()
        sigma = eta * ((1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev)).clamp(min=0).sqrt()
        direction = (1 - a_prev - sigma ** 2).clamp(min=0).sqrt() * eps
        out = a_prev.sqrt() * x0 + direction
        if eta > 0 and prev >= 0:
            out = out + sigma * torch.randn(x.shape, generator=generator, device=x.device, dtype=torch.float64)
        x = out.to(x.dtype)
    return x
