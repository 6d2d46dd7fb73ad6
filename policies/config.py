"""The DPA-FTG policy config (``configs/policies/dpaftg.yaml``): data windows, the three networks, training.

Every dimension that depends on the cell (robots, dofs, force sensors, cameras) comes from the dataset's
attrs and the cell config, never from here; this file holds only the method's own choices. The whole config
is stored in every checkpoint and checked against the weights when it is loaded.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel, validate_source
from dpaftg_ctrl.config.overrides import apply_overrides
from dpaftg_ctrl.config.yaml_source import load_yaml, parse_yaml

__all__ = ["AblationConfig", "DataConfig", "DpaftgConfig", "MotionConfig", "PlannerConfig", "TrainConfig",
           "VqvaeConfig", "load_policy_config", "parse_policy_config"]


class DataConfig(StrictModel):
    horizon: int = Field(12, ge=2, description="H: control steps per skill window (one planner period at 60/5 Hz)")
    history_steps: int = Field(24, ge=1, description="T_h: samples of the planner's joint and force history")
    history_stride: int = Field(10, ge=1, description="control steps between those samples: 24 x 10 = 4 s, long "
                                "enough to tell a first bond from the last (a 0.2 s history ended chiseling early)")
    image_size: tuple[int, int] = Field((64, 64), description="(height, width) the planner's images are resized to")
    cameras: tuple[str, ...] | None = Field(None, description="cameras the planner sees; None: all of the dataset")
    window_stride: int = Field(2, ge=1, description="control steps between VQ-VAE / motion training windows")
    val_fraction: float = Field(0.1, ge=0.0, lt=1.0, description="episodes held out for validation")
    episodes: Literal["all", "successful"] = Field(
        "successful", description="which recorded episodes to learn from: 'successful' drops those whose metrics "
        "say the demonstration failed (a DART episode that ended in an abort teaches the moments before it)")
    disturbed_for: tuple[Literal["vqvae", "planner", "motion"], ...] = Field(
        ("planner", "motion"), description="the stages that learn from demonstrations recorded under a command "
        "disturbance (`dpaftg collect --disturbance`); the others see only undisturbed ones, and the "
        "normalisers are fitted on what the VQ-VAE sees. The skills come from clean demonstrations (with "
        "disturbed ones in the VQ-VAE, the demonstration's own codes drove the chisel 5-8 cm past the "
        "expert's approach); the planner and pi_motion learn the recoveries (docs/learning.md)")


class TrainConfig(StrictModel):
    """Optimisation of one stage."""

    epochs: int = Field(30, ge=1)
    batch_size: int = Field(256, ge=1)
    lr: PositiveFloat = 1e-3
    weight_decay: float = Field(0.0, ge=0.0)
    grad_clip: float = Field(1.0, ge=0.0, description="0: no clipping")
    max_minutes: float | None = Field(None, gt=0, description="stop the stage after this wall time")
    ema_power: float | None = Field(
        None, gt=0.0, description="keep an exponential moving average of the weights, decay 1 - (1 + step)^-power "
        "(Diffusion Policy's warm-up: 0.75), validate with it and end the stage with it; None: the last weights")
    ema_max_decay: float = Field(0.9999, gt=0.0, lt=1.0, description="cap of the EMA decay")


class VqvaeConfig(StrictModel):
    codebook_size: int = Field(16, ge=2, description="K")
    latent_dim: int = Field(16, ge=1, description="D_z")
    encoder_channels: int = Field(64, ge=4)
    hidden_dim: int = Field(128, ge=4, description="GRU hidden size of the decoder (and of pi_motion)")
    head_hidden: int = Field(128, ge=4, description="hidden width of the action / force heads")
    force_weight: float = Field(0.5, ge=0.0, description="lambda of the auxiliary force reconstruction")
    commitment: float = Field(0.25, ge=0.0, description="beta of the commitment loss")
    codebook_update: Literal["ema", "loss"] = "ema"
    ema_decay: float = Field(0.95, gt=0.0, lt=1.0)
    kmeans_init: bool = True
    kmeans_iters: int = Field(20, ge=1)
    dead_code_threshold: float = Field(1.0, ge=0.0, description="EMA assignments below which a code is restarted")
    restart_every: int = Field(50, ge=1, description="optimiser steps between dead-code checks")
    drift_weight: float = Field(
        0.0, ge=0.0, description="weight of the error in each window's mean action, beside the per-step "
        "reconstruction: a skill's displacement (the chisel's insertion, a slow drift under its 12 Hz stroke) "
        "then decides which code a window gets, not the stroke's phase")
    train: TrainConfig = Field(default_factory=lambda: TrainConfig(epochs=30, batch_size=256, lr=2e-3))


class PlannerConfig(StrictModel):
    latent_horizon: int = Field(1, ge=1, description="future latents denoised jointly (the first is published)")
    lead_steps: int = Field(6, ge=0, description="control steps between a plan's observation and the skill "
                            "window it targets: the planner latency it is trained for (6 = 0.1 s at 60 Hz)")
    unet_channels: tuple[int, ...] = Field((64, 128), min_length=1)
    kernel_size: int = Field(3, ge=1)
    step_embed_dim: int = Field(64, ge=4)
    image_backbone: Literal["keypoints", "resnet18_gn"] = Field(
        "keypoints", description="compact spatial-softmax CNN trained end to end (CPU), or the paper's ResNet-18-GN")
    keypoints: int = Field(32, ge=1, description="spatial-softmax keypoints per camera (keypoints backbone)")
    keypoint_channels: int = Field(16, ge=4, description="width of the keypoint CNN's first layer")
    image_shift: int = Field(4, ge=0, description="random-shift augmentation in training, pixels (0: off)")
    image_feature_dim: int = Field(64, ge=1, description="per-camera feature after the image backbone")
    image_encoder_weights: Path | None = Field(None, description="local safetensors file: ResNet-18 weights, frozen")
    image_groups: int = Field(8, ge=1, description="GroupNorm groups of the ResNet-18")
    image_encoder: Literal["shared", "per_camera"] = Field(
        "shared", description="one ResNet-18 over the batch of all cameras (faster) or one per camera")
    joint_history: bool = Field(True, description="the history 1D-CNN reads the T_h joint history beside the "
                                "force history (the paper's o_slow); False: only the current q")
    force_feature_dim: int = Field(32, ge=1)
    force_channels: int = Field(32, ge=1)
    train_steps: int = Field(20, ge=2, description="diffusion steps of the DDPM forward process")
    beta_schedule: Literal["squaredcos_cap_v2", "linear"] = "squaredcos_cap_v2"
    targets: Literal["encoder", "executor"] = Field(
        "encoder", description="the code each planner sample learns: the VQ-VAE encoder's code of the window "
        "the demonstrator executed (the paper), or the code under which the trained pi_motion reproduces that "
        "window best (needs pi_motion trained first; docs/learning.md item 49)")
    sampler: Literal["ddim", "ddpm"] = "ddpm"
    ddim_steps: int = Field(8, ge=1)
    plan_samples: int = Field(8, ge=1, description="latents drawn per plan (one batch); the code most of them "
                              "snap to is published (held-out code accuracy 68% with 1, 79% with 8)")
    ddim_eta: float = Field(0.0, ge=0.0)
    clip_sample: float | None = Field(3.0, gt=0, description="clip the predicted clean latent (normalised units)")
    train: TrainConfig = Field(default_factory=lambda: TrainConfig(epochs=60, batch_size=128, lr=1e-3,
                                                                   weight_decay=1e-6))

    @model_validator(mode="after")
    def _steps(self) -> PlannerConfig:
        if self.ddim_steps > self.train_steps:
            raise ValueError(f"ddim_steps ({self.ddim_steps}) exceeds train_steps ({self.train_steps})")
        return self


class MotionConfig(StrictModel):
    noise_force: float = Field(0.1, ge=0.0, description="std of the Gaussian noise on F_t (normalised units)")
    noise_q: float = Field(0.05, ge=0.0, description="std of the noise on q_t (normalised units)")
    noise_qd: float = Field(1.0, ge=0.0, description="std of the noise on qdot_t (normalised units); as large as "
                            "qdot's own spread, so that pi_motion cannot copy qdot_t into a_t")
    hidden_reset: Literal["plan", "episode"] = Field(
        "plan", description="start each new plan from the decoder's initial state, or carry h across plans")
    sequence_windows: int = Field(2, ge=1, description="windows per training sequence (hidden_reset: episode)")
    drift_weight: float = Field(
        0.0, ge=0.0, description="weight of the error in each plan window's mean action (where the window takes "
        "the arm), added to the per-step MSE: the chisel's insertion is a slow drift under a fast oscillation, "
        "which a per-step loss barely sees")
    grip_min_ticks: int = Field(
        6, ge=1, description="at run time the gripper is commanded the narrowest width pi_motion predicted over "
        "this many newest ticks: a closing passes at once, an opening once it persists (1: as predicted; "
        "docs/learning.md item 39)")
    train: TrainConfig = Field(default_factory=lambda: TrainConfig(epochs=60, batch_size=256, lr=5e-4))


class AblationConfig(StrictModel):
    """The paper's ablations (Table 3) as switches; all off is the full method."""

    fixed_skill: int | Literal["most_used"] | None = Field(
        None, description="no task selection: always publish this code (or the most used one)")
    no_force: bool = Field(False, description="no F_t in pi_motion")
    no_vq: bool = Field(False, description="continuous latent z_e to the controller (plain autoencoder)")
    no_transfer: bool = Field(False, description="pi_motion from scratch instead of from the decoder")


class DpaftgConfig(StrictModel):
    policy: Literal["dpaftg"] = "dpaftg"
    seed: int = 0
    device: str = Field("cpu", description="'cpu', 'cuda', 'cuda:1', ...")
    data: DataConfig = Field(default_factory=DataConfig)
    vqvae: VqvaeConfig = Field(default_factory=VqvaeConfig)
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    motion: MotionConfig = Field(default_factory=MotionConfig)
    ablation: AblationConfig = Field(default_factory=AblationConfig)

    @model_validator(mode="after")
    def _ablations(self) -> DpaftgConfig:
        fixed = self.ablation.fixed_skill
        if isinstance(fixed, int) and not 0 <= fixed < self.vqvae.codebook_size:
            raise ValueError(f"ablation.fixed_skill ({fixed}) is not a code of a {self.vqvae.codebook_size}-code "
                             "codebook")
        if fixed is not None and self.ablation.no_vq:
            raise ValueError("ablation.fixed_skill needs the codebook; it cannot be combined with no_vq")
        return self


def load_policy_config(path: str | Path, overrides: Sequence[str] = ()) -> DpaftgConfig:
    """Load and validate a policy YAML file with its ``--set`` overrides applied; raises ConfigError with file,
    line (or override) and key path of each fault."""
    return validate_source(DpaftgConfig, apply_overrides(load_yaml(path), overrides))


def parse_policy_config(text: str, file: str = "<string>") -> DpaftgConfig:
    return validate_source(DpaftgConfig, parse_yaml(text, file))
