"""Configs of the baselines (``configs/policies/{dp,dp_force,rdp,bc}.yaml``).

They reuse the DPA-FTG blocks' settings: ``DataConfig`` (``horizon`` is the action chunk length here),
``PlannerConfig`` (the slow-context encoder, the FiLM U-Net and the noise schedule of the diffusion model) and
``TrainConfig``. Cell-dependent sizes come from the dataset, never from here. The whole config is stored in
each checkpoint and checked against the weights on load.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel, validate_source
from dpaftg_ctrl.config.errors import ConfigError
from dpaftg_ctrl.config.overrides import apply_overrides
from dpaftg_ctrl.config.yaml_source import YamlSource, load_yaml, parse_yaml
from dpaftg_ctrl.policies.config import DataConfig, PlannerConfig, TrainConfig

__all__ = ["BASELINE_POLICIES", "BaselineConfig", "BcConfig", "BcDataConfig", "DiffusionPolicyConfig", "RdpConfig",
           "TokenizerConfig", "load_baseline_config", "parse_baseline_config"]

BASELINE_POLICIES = ("dp", "dp_force", "rdp", "bc")


def _chunk_data() -> DataConfig:
    return DataConfig(horizon=24, window_stride=2, history_steps=12, history_stride=1)


def _diffusion() -> PlannerConfig:
    # Diffusion Policy's own settings: 100 DDPM training steps, DDIM at inference, no latent lead, and the
    # weights' moving average (its EMAModel: power 0.75, max decay 0.9999) as the model it evaluates
    return PlannerConfig(unet_channels=(64, 128, 256), train_steps=100, sampler="ddim", lead_steps=0, plan_samples=1,
                         train=TrainConfig(epochs=60, batch_size=64, lr=3e-4, weight_decay=1e-6, ema_power=0.75))


def _check_latent_horizon(diffusion: PlannerConfig, policy: str) -> None:
    if diffusion.latent_horizon != 1:
        raise ValueError(f"diffusion.latent_horizon is not used by '{policy}' (the chunk length is data.horizon); "
                         "leave it at 1")


class DiffusionPolicyConfig(StrictModel):
    """DP-Vanilla (``dp``: images + joint configuration) and DP with force (``dp_force``: + force history).

    The plan is a chunk of ``data.horizon`` control steps of [joint velocities, gripper widths] starting at the
    observation time; it is played back open-loop until the next plan becomes visible.
    """

    policy: Literal["dp", "dp_force"] = "dp"
    seed: int = 0
    device: str = Field("cpu", description="'cpu', 'cuda', 'cuda:1', ...")
    data: DataConfig = Field(default_factory=_chunk_data)
    diffusion: PlannerConfig = Field(default_factory=_diffusion)

    @model_validator(mode="after")
    def _horizon(self) -> DiffusionPolicyConfig:
        _check_latent_horizon(self.diffusion, self.policy)
        return self

    @property
    def uses_force(self) -> bool:
        return self.policy == "dp_force"


class TokenizerConfig(StrictModel):
    """RDP's asymmetric tokenizer: a 1D-CNN encoder of the action chunk (actions only) to a short latent
    sequence, and a light decoder that reads the latent chunk, the chunk step and the newest wrench."""

    latent_dim: int = Field(8, ge=1, description="D of each latent step")
    downsample: int = Field(4, ge=1, description="control steps per latent step (a power of two)")
    channels: int = Field(64, ge=4)
    decoder_hidden: int = Field(128, ge=4)
    noise_force: float = Field(0.1, ge=0.0, description="std of the noise on the decoder's wrench (normalised)")
    latent_reg: float = Field(1e-4, ge=0.0, description="weight of an L2 penalty on the latents")
    train: TrainConfig = Field(default_factory=lambda: TrainConfig(epochs=40, batch_size=256, lr=1e-3))

    @field_validator("downsample")
    @classmethod
    def _pow2(cls, v: int) -> int:
        if v & (v - 1):
            raise ValueError(f"must be a power of two, got {v}")
        return v


class RdpConfig(StrictModel):
    """Reactive Diffusion Policy: slow latent diffusion over the tokenizer's latent chunk (vision + force +
    proprioception context), fast decoder at ``fast_hz`` with the newest wrench as the tactile signal."""

    policy: Literal["rdp"] = "rdp"
    seed: int = 0
    device: str = "cpu"
    fast_hz: PositiveFloat = Field(20.0, description="rate of the fast reactive policy (the runtime holds it)")
    data: DataConfig = Field(default_factory=_chunk_data)
    tokenizer: TokenizerConfig = Field(default_factory=TokenizerConfig)
    diffusion: PlannerConfig = Field(default_factory=_diffusion)

    @model_validator(mode="after")
    def _horizon(self) -> RdpConfig:
        _check_latent_horizon(self.diffusion, self.policy)
        return self

    @property
    def latent_steps(self) -> int:
        return -(-self.data.horizon // self.tokenizer.downsample)


class BcDataConfig(StrictModel):
    """BC's samples: every ``window_stride``-th control row with the newest frame of each camera."""

    image_size: tuple[int, int] = Field((64, 64), description="(height, width) the images are resized to")
    cameras: tuple[str, ...] | None = Field(None, description="cameras BC sees; None: all of the dataset")
    window_stride: int = Field(1, ge=1, description="control rows between training samples")
    val_fraction: float = Field(0.1, ge=0.0, lt=1.0, description="episodes held out for validation")
    episodes: Literal["all", "successful"] = Field("successful", description="as DPA-FTG's data.episodes")


class BcConfig(StrictModel):
    """Behaviour cloning at the control rate: newest frame of each camera (the same image backbone as
    DPA-FTG's planner) + [F_t, q_t, qdot_t] -> [joint velocities, gripper widths], trained by regression."""

    policy: Literal["bc"] = "bc"
    seed: int = 0
    device: str = "cpu"
    data: BcDataConfig = Field(default_factory=BcDataConfig)
    image_backbone: Literal["keypoints", "resnet18_gn"] = "keypoints"
    keypoints: int = Field(32, ge=1)
    keypoint_channels: int = Field(16, ge=4)
    image_shift: int = Field(4, ge=0, description="random-shift augmentation in training, pixels")
    image_feature_dim: int = Field(64, ge=1)
    image_encoder_weights: Path | None = Field(None, description="local safetensors ResNet-18 weights, frozen")
    image_groups: int = Field(8, ge=1)
    image_encoder: Literal["shared", "per_camera"] = "shared"
    hidden: int = Field(256, ge=4)
    layers: int = Field(3, ge=2)
    noise_force: float = Field(0.1, ge=0.0)
    noise_q: float = Field(0.05, ge=0.0)
    noise_qd: float = Field(1.0, ge=0.0, description="as DPA-FTG's pi_motion: qdot's own spread")
    train: TrainConfig = Field(default_factory=lambda: TrainConfig(epochs=30, batch_size=256, lr=1e-3))


BaselineConfig = DiffusionPolicyConfig | RdpConfig | BcConfig
_MODELS: dict[str, type[StrictModel]] = {"dp": DiffusionPolicyConfig, "dp_force": DiffusionPolicyConfig,
                                         "rdp": RdpConfig, "bc": BcConfig}


def config_model(policy: object) -> type[StrictModel]:
    if policy not in _MODELS:
        raise ValueError(f"policy '{policy}' is not a baseline; baselines: {list(BASELINE_POLICIES)}")
    return _MODELS[str(policy)]


def _validate(source: YamlSource) -> BaselineConfig:
    data = source.data
    policy = data.get("policy") if isinstance(data, dict) else None
    if isinstance(data, dict) and policy not in _MODELS:
        raise ConfigError([source.fault(("policy",), f"'{policy}' is not a baseline; one of "
                                                      f"{list(BASELINE_POLICIES)}")])
    return validate_source(_MODELS.get(str(policy), DiffusionPolicyConfig), source)  # type: ignore[return-value]


def load_baseline_config(path: str | Path, overrides: Sequence[str] = ()) -> BaselineConfig:
    """Load and validate a baseline's policy YAML (its ``policy`` key picks the model) with its ``--set``
    overrides applied."""
    return _validate(apply_overrides(load_yaml(path), overrides))


def parse_baseline_config(text: str, file: str = "<string>") -> BaselineConfig:
    return _validate(parse_yaml(text, file))


def config_from_dict(d: dict) -> BaselineConfig:
    """A stored checkpoint config back into its model (pydantic ValidationError on a bad entry)."""
    return config_model(d.get("policy")).model_validate(d)  # type: ignore[return-value]
