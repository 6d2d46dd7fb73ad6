"""DP-Vanilla (``dp``) and DP with force (``dp_force``): Diffusion Policy (Chi et al. 2023) over action chunks.

``plan`` denoises a chunk of ``data.horizon`` control steps of [joint velocities of both arms, gripper widths]
with the FiLM 1D U-Net conditioned on the slow context (DP-Vanilla: the newest frame of each camera and the
joint configuration; DP with force: the same plus the force history, i.e. DPA-FTG's planner context). The
chunk starts at the observation time. ``act`` plays it back open-loop with a time cursor: the row of the
current control time, whatever the force does, until the next plan becomes visible; past the chunk's end the
arms are commanded to stand still. That open-loop window is the "open-loop commitment" the paper analyses.

``load_policy(cell, checkpoint, **options)`` is the loader of the ``dp`` and ``dp_force`` rows of
``dpaftg_ctrl.policy_registry``. Options:
``sampler`` ("ddim" | "ddpm"), ``ddim_steps``, ``seed``, ``device``, ``planner_threads``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from dpaftg_ctrl.policies.baselines.common import (
    IoAdapter,
    build_policy,
    chunk_index,
    load_model,
    require_stages,
)
from dpaftg_ctrl.policies.baselines.config import DiffusionPolicyConfig
from dpaftg_ctrl.policies.data.episodes import DatasetSpec
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policies.planner import TaskPlanner
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.types import Action, FastObservation, SlowObservation

__all__ = ["DP_STAGES", "ChunkDiffusionModel", "DiffusionPolicy", "chunk_planner", "diffusion_sample", "load_policy",
           "load_trained"]

DP_STAGES = ("diffusion",)


def chunk_planner(cfg: Any, spec: DatasetSpec, *, length: int, out_dim: int, uses_force: bool,
                  load_image_weights: bool) -> TaskPlanner:
    """A conditional DDPM over (length, out_dim) sequences on the slow context (shared with RDP)."""
    pcfg = cfg.diffusion.model_copy(update={"latent_horizon": length})
    if not load_image_weights:
        pcfg = pcfg.model_copy(update={"image_encoder_weights": None})
    planner = TaskPlanner(pcfg, latent_dim=out_dim, cameras=len(spec.camera_order),
                          force_dim=spec.wrench_dim if uses_force else 0, q_dim=spec.action_dim,
                          image_size=tuple(cfg.data.image_size))
    if not load_image_weights and cfg.diffusion.image_encoder_weights is not None:
        planner.encoder.frozen = True  # same graph as in training: the backbone stays frozen
        planner.encoder.backbones.requires_grad_(False)
    return planner


class ChunkDiffusionModel(nn.Module):
    def __init__(self, cfg: DiffusionPolicyConfig, spec: DatasetSpec, *, load_image_weights: bool = True) -> None:
        super().__init__()
        self.cfg, self.spec = cfg, spec
        self.out_dim = spec.action_dim + spec.gripper_dim
        self.planner = chunk_planner(cfg, spec, length=cfg.data.horizon, out_dim=self.out_dim,
                                     uses_force=cfg.uses_force, load_image_weights=load_image_weights)


def diffusion_sample(planner: TaskPlanner, images: np.ndarray | None, fn: np.ndarray, qn: np.ndarray, *,
                     sampler: str, steps: int, generator: torch.Generator, threads: int | None) -> np.ndarray:
    """One normalised sequence (L, D) from p(x | o_slow); ``fn`` is empty (T_h, 0) without force."""
    device = next(planner.parameters()).device
    img = None if images is None else torch.from_numpy(images)[None].to(device)
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        with torch.inference_mode():
            cond = planner.condition(img, torch.from_numpy(fn).float()[None].to(device),
                                     torch.from_numpy(qn).float()[None].to(device))
            x = planner.sample(cond, sampler=sampler, steps=steps, generator=generator)
    finally:
        torch.set_num_threads(before)
    return x[0].double().cpu().numpy()


class DiffusionPolicy(Policy):
    def __init__(self, model: ChunkDiffusionModel, norms: NormalizerSet, meta: dict[str, Any], *, cell: Any = None,
                 sampler: str | None = None, ddim_steps: int | None = None, seed: int = 0,
                 planner_threads: int | None = None) -> None:
        require_stages(meta, DP_STAGES)
        self.model, self.cfg, self.spec, self.meta = model.eval(), model.cfg, model.spec, meta
        self.name = self.cfg.policy
        self.sampler = sampler or self.cfg.diffusion.sampler
        if self.sampler not in ("ddim", "ddpm"):
            raise ValueError(f"sampler must be 'ddim' or 'ddpm', got '{self.sampler}'")
        self.ddim_steps = ddim_steps or self.cfg.diffusion.ddim_steps
        self.seed, self.planner_threads = seed, planner_threads
        self.io = IoAdapter(self.spec, norms, history_steps=self.cfg.data.history_steps,
                            image_size=self.cfg.data.image_size, cell=cell, who=self.name)
        self.device = next(model.parameters()).device
        self.reset(seed)

    @property
    def requirements(self) -> PolicyRequirements:
        cams = self.spec.camera_order
        return PolicyRequirements(cameras=tuple(cams), image_size=tuple(self.cfg.data.image_size) if cams else None,
                                  image_history=1, history_steps=self.cfg.data.history_steps)

    def reset(self, seed: int | None = None) -> None:
        self._gen = torch.Generator(device=self.device).manual_seed(self.seed if seed is None else seed)
        self._last_widths: np.ndarray | None = None

    def plan(self, slow_obs: SlowObservation) -> Plan:
        fn, qn = self.io.slow_arrays(slow_obs)
        if not self.cfg.uses_force:
            fn = np.zeros((qn.shape[0], 0))
        x = diffusion_sample(self.model.planner, self.io.images(slow_obs), fn, qn, sampler=self.sampler,
                             steps=self.ddim_steps, generator=self._gen, threads=self.planner_threads)
        chunk = x * self.io.out_std + self.io.out_mean
        if not np.all(np.isfinite(chunk)):
            raise ValueError(f"{self.name}.plan: the diffusion model produced a non-finite chunk")
        steps = self.cfg.diffusion.train_steps if self.sampler == "ddpm" else self.ddim_steps
        return Plan(slow_obs.stamp, chunk, {"skill": -1, "sampler": self.sampler, "steps": steps})

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        """The chunk row of this control time; the force in ``fast_obs`` is not looked at (open loop)."""
        if plan is None or plan.payload is None:
            return self.io.hold(fast_obs)
        chunk = np.asarray(plan.payload, dtype=np.float64)
        if chunk.shape != (self.cfg.data.horizon, self.io.out_dim) or not np.all(np.isfinite(chunk)):
            raise ValueError(f"{self.name}.act: plan payload must be a finite "
                             f"({self.cfg.data.horizon}, {self.io.out_dim}) chunk")
        i = chunk_index(plan.stamp, fast_obs.stamp, self.spec.control_hz)
        if i >= chunk.shape[0]:  # chunk exhausted before the next plan: stand still, grippers hold
            row = np.concatenate([np.zeros(self.spec.action_dim), chunk[-1, self.spec.action_dim:]])
        else:
            row = chunk[i]
        return self.io.action(row, normalised=False)


def load_trained(checkpoint: str | Path, device: str | torch.device = "cpu"
                 ) -> tuple[ChunkDiffusionModel, NormalizerSet, dict[str, Any]]:
    return load_model(checkpoint, ("dp", "dp_force"), DiffusionPolicyConfig,
                      lambda cfg, spec: ChunkDiffusionModel(cfg, spec, load_image_weights=False),
                      device=device, what="a diffusion-policy")


def load_policy(cell: Any, checkpoint: str | Path | None, **options: Any) -> DiffusionPolicy:
    return build_policy(cell, checkpoint, options, name="dp / dp_force", config_file="dp", load=load_trained,
                        policy_cls=DiffusionPolicy)
