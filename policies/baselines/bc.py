"""BC: behaviour cloning (Mandlekar et al. 2021) as one network at the control rate.

a_t = MLP([image features, F_t, q_t, qdot_t]) with the same visual encoder as DPA-FTG's planner (ResNet-18-GN
per camera frame, then a linear projection) and DPA-FTG's instantaneous fast inputs. Images only change at the
planner rate, so ``plan`` encodes the newest frame of each camera once and publishes the features as its
payload (a flat float vector, so a plan computed in a planner process reaches the control process over the
bus); ``act`` runs the MLP on them and the current fast observation, deterministic, every control tick.
Without cameras ``plan`` publishes nothing and ``act`` needs no plan.

``load_policy(cell, checkpoint, **options)`` is the loader of the ``bc`` row of ``dpaftg_ctrl.policy_registry``.
Options: ``device``, ``seed``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from dpaftg_ctrl.policies.baselines.common import IoAdapter, build_policy, load_model, require_stages
from dpaftg_ctrl.policies.baselines.config import BcConfig
from dpaftg_ctrl.policies.data.episodes import DatasetSpec
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policies.nets.mlp import mlp
from dpaftg_ctrl.policies.nets.obs_encoder import SlowObsEncoder
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.types import Action, FastObservation, SlowObservation

__all__ = ["BC_STAGES", "BcNet", "BcPolicy", "load_policy", "load_trained"]

BC_STAGES = ("bc",)


class BcNet(nn.Module):
    def __init__(self, cfg: BcConfig, spec: DatasetSpec, *, load_image_weights: bool = True) -> None:
        super().__init__()
        self.cfg, self.spec = cfg, spec
        self.out_dim = spec.action_dim + spec.gripper_dim
        self.fast_dim = spec.wrench_dim + 2 * spec.action_dim
        weights = cfg.image_encoder_weights if load_image_weights else None
        self.encoder = SlowObsEncoder(len(spec.camera_order), 0, 0, image_feature_dim=cfg.image_feature_dim,
                                      groups=cfg.image_groups, shared=cfg.image_encoder == "shared",
                                      weights=weights, backbone=cfg.image_backbone,
                                      image_size=tuple(cfg.data.image_size), keypoints=cfg.keypoints,
                                      keypoint_channels=cfg.keypoint_channels, image_shift=cfg.image_shift)
        if not load_image_weights and cfg.image_encoder_weights is not None:
            self.encoder.frozen = True
            self.encoder.backbones.requires_grad_(False)
        self.feature_dim = self.encoder.out_dim
        self.head = mlp(self.feature_dim + self.fast_dim, cfg.hidden, self.out_dim, cfg.layers)
        noise = [cfg.noise_force] * spec.wrench_dim + [cfg.noise_q] * spec.action_dim + [cfg.noise_qd] * spec.action_dim
        self.register_buffer("noise_std", torch.tensor(noise, dtype=torch.float32), persistent=False)

    def features(self, images: torch.Tensor | None, backbone_feats: torch.Tensor | None = None) -> torch.Tensor:
        """(B, C, 3, h, w) uint8 frames (or their precomputed (B, C, 512) backbone features) -> (B, feature_dim).

        Only for a dataset with cameras; without, the features are an empty (B, 0) tensor."""
        ref = images if images is not None else backbone_feats
        assert ref is not None and self.spec.camera_order
        b, dev = ref.shape[0], ref.device
        return self.encoder(images, torch.zeros((b, 1, 0), device=dev), torch.zeros((b, 0), device=dev),
                            backbone_feats)

    def forward(self, feats: torch.Tensor, fast: torch.Tensor) -> torch.Tensor:
        if self.training and self.fast_dim:
            fast = fast + torch.randn_like(fast) * self.noise_std
        return self.head(torch.cat([feats, fast], dim=1))


class BcPolicy(Policy):
    name = "bc"

    def __init__(self, net: BcNet, norms: NormalizerSet, meta: dict[str, Any], *, cell: Any = None,
                 seed: int = 0) -> None:
        require_stages(meta, BC_STAGES)
        self.net, self.cfg, self.spec, self.meta = net.eval(), net.cfg, net.spec, meta
        self.io = IoAdapter(self.spec, norms, history_steps=1, image_size=self.cfg.data.image_size, cell=cell,
                            who="bc")
        self.device = next(net.parameters()).device
        self.seed = seed
        self._no_images = torch.zeros((1, 0), device=self.device)

    @property
    def requirements(self) -> PolicyRequirements:
        cams = self.spec.camera_order
        return PolicyRequirements(cameras=tuple(cams), image_size=tuple(self.cfg.data.image_size) if cams else None,
                                  image_history=1, history_steps=1)

    def plan(self, slow_obs: SlowObservation) -> Plan:
        images = self.io.images(slow_obs)
        if images is None:
            return Plan.empty(slow_obs.stamp)
        with torch.inference_mode():
            feats = self.net.features(torch.from_numpy(images)[None].to(self.device))
        payload = feats[0].double().cpu().numpy()
        if not np.all(np.isfinite(payload)):
            raise ValueError("bc.plan: the image encoder produced non-finite features")
        return Plan(slow_obs.stamp, payload, {"skill": -1})

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        if self.spec.camera_order:
            if plan is None or plan.payload is None:
                return self.io.hold(fast_obs)
            feats = np.asarray(plan.payload, dtype=np.float64)
            if feats.shape != (self.net.feature_dim,) or not np.all(np.isfinite(feats)):
                raise ValueError(f"bc.act: plan payload must be finite ({self.net.feature_dim},) image features")
            ft = torch.from_numpy(feats).float()[None].to(self.device)
        else:
            ft = self._no_images
        fast = torch.from_numpy(self.io.fast_vector(fast_obs)).float()[None].to(self.device)
        with torch.inference_mode():
            out = self.net(ft, fast)
        return self.io.action(out[0].double().cpu().numpy())


def load_trained(checkpoint: str | Path, device: str | torch.device = "cpu"
                 ) -> tuple[BcNet, NormalizerSet, dict[str, Any]]:
    return load_model(checkpoint, ("bc",), BcConfig,
                      lambda cfg, spec: BcNet(cfg, spec, load_image_weights=False), device=device,
                      what="a BC")


def load_policy(cell: Any, checkpoint: str | Path | None, **options: Any) -> BcPolicy:
    return build_policy(cell, checkpoint, options, name="bc", config_file="bc", load=load_trained,
                        policy_cls=BcPolicy)
