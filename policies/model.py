"""The DPA-FTG networks as one module (VQ-VAE, task planner, motion policy), sized from config + dataset."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from torch import nn

from dpaftg_ctrl.policies.config import DpaftgConfig
from dpaftg_ctrl.policies.data.episodes import DatasetSpec
from dpaftg_ctrl.policies.motion import MotionPolicyNet
from dpaftg_ctrl.policies.planner import TaskPlanner
from dpaftg_ctrl.policies.vqvae import VQVAE

__all__ = ["DpaftgModel", "ModelDims", "fast_noise_std"]


@dataclass(frozen=True)
class ModelDims:
    action_dim: int  # joint velocities + gripper widths (A + G)
    joint_dim: int  # A
    force_dim: int  # 6 S
    cameras: int
    use_force_fast: bool

    @classmethod
    def of(cls, cfg: DpaftgConfig, spec: DatasetSpec) -> ModelDims:
        return cls(spec.action_dim + spec.gripper_dim, spec.action_dim, spec.wrench_dim, len(spec.camera_order),
                   not cfg.ablation.no_force)

    @property
    def fast_dim(self) -> int:
        """pi_motion's fast input [F_t (unless ablated), q_t, qdot_t]."""
        return (self.force_dim if self.use_force_fast else 0) + 2 * self.joint_dim


def fast_noise_std(cfg: DpaftgConfig, dims: ModelDims) -> np.ndarray:
    m = cfg.motion
    parts = ([np.full(dims.force_dim, m.noise_force)] if dims.use_force_fast else []) + [
        np.full(dims.joint_dim, m.noise_q), np.full(dims.joint_dim, m.noise_qd)]
    return np.concatenate(parts)


class DpaftgModel(nn.Module):
    """``planner`` is None under the fixed-skill ablation (no task selection)."""

    def __init__(self, cfg: DpaftgConfig, spec: DatasetSpec, *, load_image_weights: bool = True) -> None:
        super().__init__()
        self.cfg, self.spec = cfg, spec
        self.dims = dims = ModelDims.of(cfg, spec)
        v = cfg.vqvae
        self.vqvae = VQVAE(dims.action_dim, dims.force_dim, cfg.data.horizon, codebook_size=v.codebook_size,
                           latent_dim=v.latent_dim, encoder_channels=v.encoder_channels, hidden_dim=v.hidden_dim,
                           head_hidden=v.head_hidden, ema=v.codebook_update == "ema", ema_decay=v.ema_decay,
                           quantize=not cfg.ablation.no_vq)
        self.planner: TaskPlanner | None = None
        if cfg.ablation.fixed_skill is None:
            pcfg = cfg.planner if load_image_weights else cfg.planner.model_copy(update={"image_encoder_weights": None})
            self.planner = TaskPlanner(pcfg, latent_dim=v.latent_dim, cameras=dims.cameras,
                                       force_dim=dims.force_dim, q_dim=dims.joint_dim,
                                       image_size=tuple(cfg.data.image_size))
            if not load_image_weights and cfg.planner.image_encoder_weights is not None:
                self.planner.encoder.frozen = True
                self.planner.encoder.backbones.requires_grad_(False)
        self.motion = MotionPolicyNet(v.latent_dim, dims.fast_dim, v.hidden_dim, dims.action_dim, v.head_hidden,
                                      noise_std=fast_noise_std(cfg, dims).tolist())
