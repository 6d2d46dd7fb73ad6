"""pi_task: a conditional DDPM over the skill embedding space (paper Sec. "High-Level Task Selection").

Target: the codebook vector e_{n_k} of the expert's window at planner step k (from the VQ-VAE encoder), as a
short sequence of the next ``latent_horizon`` latents, normalised by the latent normaliser. The noise
prediction eps_theta(z^(i), i, o_slow) is a 1D U-Net with FiLM conditioning on the encoded slow context; the
context is encoded once per plan and shared by all denoising steps. Sampling: DDPM over all training steps
or DDIM over a few; the caller snaps the first latent to the nearest code.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dpaftg_ctrl.policies.config import PlannerConfig
from dpaftg_ctrl.policies.diffusion import NoiseSchedule, ddim_sample, ddpm_sample
from dpaftg_ctrl.policies.diffusion.ddpm import EpsFn
from dpaftg_ctrl.policies.nets.obs_encoder import SlowObsEncoder
from dpaftg_ctrl.policies.nets.unet1d import ConditionalUnet1D

__all__ = ["TaskPlanner"]


class TaskPlanner(nn.Module):
    def __init__(self, cfg: PlannerConfig, *, latent_dim: int, cameras: int, force_dim: int, q_dim: int,
                 image_size: tuple[int, int] = (96, 96)) -> None:
        super().__init__()
        self.cfg = cfg
        self.latent_dim = latent_dim
        self.encoder = SlowObsEncoder(cameras, force_dim, q_dim, image_feature_dim=cfg.image_feature_dim,
                                      force_feature_dim=cfg.force_feature_dim, force_channels=cfg.force_channels,
                                      groups=cfg.image_groups, shared=cfg.image_encoder == "shared",
                                      weights=cfg.image_encoder_weights, backbone=cfg.image_backbone,
                                      image_size=image_size, keypoints=cfg.keypoints,
                                      keypoint_channels=cfg.keypoint_channels, image_shift=cfg.image_shift,
                                      joint_history=cfg.joint_history)
        self.unet = ConditionalUnet1D(latent_dim, self.encoder.out_dim, cfg.unet_channels, cfg.kernel_size,
                                      cfg.step_embed_dim)
        self.schedule = NoiseSchedule(cfg.train_steps, cfg.beta_schedule)

    def condition(self, images: torch.Tensor | None, force_hist: torch.Tensor, q_hist: torch.Tensor,
                  image_feats: torch.Tensor | None = None) -> torch.Tensor:
        """The FiLM condition: the slow context encoded (the current q is the history's last row)."""
        return self.encoder(images, force_hist, q_hist[:, -1], image_feats, q_hist=q_hist)

    def loss(self, cond: torch.Tensor, target: torch.Tensor, generator: torch.Generator | None = None
             ) -> torch.Tensor:
        """DDPM noise-prediction loss for clean normalised latents ``target`` (B, L, D)."""
        noise = torch.randn(target.shape, generator=generator, device=target.device)
        t = self.schedule.sample_steps(target.shape[0], generator, target.device)
        noisy = self.schedule.add_noise(target, noise, t)
        return F.mse_loss(self.unet(noisy, t, cond), noise)

    def sample(self, cond: torch.Tensor, *, sampler: str | None = None, steps: int | None = None,
               generator: torch.Generator | None = None, eps_fn: EpsFn | None = None) -> torch.Tensor:
        """Normalised latents (B, L, D) drawn from p(z | o_slow). ``eps_fn``: another evaluation of this
        planner's U-Net for ``cond`` (the run time's ``SingleLatentUnet``); the draws are the same."""
        sampler = sampler or self.cfg.sampler
        x = torch.randn((cond.shape[0], self.cfg.latent_horizon, self.latent_dim), generator=generator,
                        device=cond.device)

        def eps(x_t: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
            return self.unet(x_t, step, cond)

        if eps_fn is not None:
            eps = eps_fn

        if sampler == "ddpm":
            return ddpm_sample(eps, self.schedule, x, clip=self.cfg.clip_sample, generator=generator)
        if sampler == "ddim":
            return ddim_sample(eps, self.schedule, x, steps or self.cfg.ddim_steps, eta=self.cfg.ddim_eta,
                               clip=self.cfg.clip_sample, generator=generator)
        raise ValueError(f"unknown sampler '{sampler}' (ddpm or ddim)")
