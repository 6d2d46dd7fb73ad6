"""Diffusion noise schedules and samplers (DDPM, DDIM), independent of any network.

A sampler gets the noise prediction as a callable ``eps(x, step) -> tensor``, so the same code serves the
DPA-FTG latent planner and the action-chunk baselines.
"""

from dpaftg_ctrl.policies.diffusion.ddim import ddim_sample
from dpaftg_ctrl.policies.diffusion.ddpm import ddpm_sample
from dpaftg_ctrl.policies.diffusion.schedule import NoiseSchedule

__all__ = ["NoiseSchedule", "ddim_sample", "ddpm_sample"]
