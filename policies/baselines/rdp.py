"""RDP, Reactive Diffusion Policy (Xue et al. 2025), with the wrist wrench as the tactile signal.

- Asymmetric tokenizer: a 1D-CNN encoder compresses an action chunk (actions only) into a short latent chunk
  (``data.horizon / tokenizer.downsample`` steps of ``latent_dim``); a light decoder turns the latent chunk,
  a chunk step and the wrench at that step into the action of that step. Only the decoder sees force.
- Slow policy: latent diffusion (the FiLM 1D U-Net on the same slow context as DPA-FTG's planner: images,
  force history, joint configuration) samples the latent chunk at the planner rate; it is the plan payload.
- Fast policy at ``fast_hz`` (20 Hz, ``requirements.act_hz``: the runtime calls ``act`` every third 60 Hz tick
  and holds the action): decodes the step of the current control time with the newest wrench.

``load_policy(cell, checkpoint, **options)`` is the loader of the ``rdp`` row of ``dpaftg_ctrl.policy_registry``;
options as for DP.
"""

from __future__ import annotations

import math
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
from dpaftg_ctrl.policies.baselines.config import RdpConfig
from dpaftg_ctrl.policies.baselines.diffusion_policy import chunk_planner, diffusion_sample
from dpaftg_ctrl.policies.checkpoint import CheckpointError
from dpaftg_ctrl.policies.data.episodes import DatasetSpec
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.types import Action, FastObservation, SlowObservation

__all__ = ["RDP_STAGES", "AsymmetricTokenizer", "RdpModel", "RdpPolicy", "load_policy", "load_trained"]

RDP_STAGES = ("tokenizer", "diffusion")


class ChunkEncoder(nn.Module):
    """(B, L, A') normalised action chunk -> (B, ceil(L / downsample), D) latent chunk."""

    def __init__(self, in_dim: int, latent_dim: int, channels: int, downsample: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Conv1d(in_dim, channels, 3, padding=1), nn.Mish()]
        for _ in range(int(math.log2(downsample))):
            layers += [nn.Conv1d(channels, channels, 3, stride=2, padding=1), nn.Mish()]
        layers.append(nn.Conv1d(channels, latent_dim, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, chunk: torch.Tensor) -> torch.Tensor:
        return self.net(chunk.transpose(1, 2)).transpose(1, 2)


class ForceDecoder(nn.Module):
    """a_i = MLP(ctx(z) + e_i + W F_i): the latent chunk's context once per plan, then cheap per step."""

    def __init__(self, latent_steps: int, latent_dim: int, horizon: int, *, force_dim: int, out_dim: int,
                 hidden: int) -> None:
        super().__init__()
        self.context = nn.Sequential(nn.Linear(latent_steps * latent_dim, hidden), nn.Mish(),
                                     nn.Linear(hidden, hidden))
        self.step_embed = nn.Embedding(horizon, hidden)
        self.force = nn.Linear(force_dim, hidden) if force_dim else None
        self.head = nn.Sequential(nn.Mish(), nn.Linear(hidden, hidden), nn.Mish(), nn.Linear(hidden, out_dim))
        self.horizon = horizon

    def context_of(self, latents: torch.Tensor) -> torch.Tensor:
        return self.context(latents.flatten(1))

    def from_context(self, ctx: torch.Tensor, steps: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
        """ctx (B, hidden), steps (B, K) long, force (B, K, F) -> (B, K, out)."""
        h = ctx[:, None] + self.step_embed(steps)
        if self.force is not None:
            h = h + self.force(force)
        return self.head(h)

    def forward(self, latents: torch.Tensor, steps: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
        return self.from_context(self.context_of(latents), steps, force)


class AsymmetricTokenizer(nn.Module):
    def __init__(self, cfg: RdpConfig, out_dim: int, force_dim: int) -> None:
        super().__init__()
        t = cfg.tokenizer
        self.encoder = ChunkEncoder(out_dim, t.latent_dim, t.channels, t.downsample)
        self.decoder = ForceDecoder(cfg.latent_steps, t.latent_dim, cfg.data.horizon, force_dim=force_dim,
                                    out_dim=out_dim, hidden=t.decoder_hidden)

    def reconstruct(self, chunk: torch.Tensor, force: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encoder(chunk)
        steps = torch.arange(chunk.shape[1], device=chunk.device).expand(chunk.shape[0], -1)
        return self.decoder(z, steps, force), z


class RdpModel(nn.Module):
    def __init__(self, cfg: RdpConfig, spec: DatasetSpec, *, load_image_weights: bool = True) -> None:
        super().__init__()
        self.cfg, self.spec = cfg, spec
        self.out_dim = spec.action_dim + spec.gripper_dim
        self.tokenizer = AsymmetricTokenizer(cfg, self.out_dim, spec.wrench_dim)
        self.planner = chunk_planner(cfg, spec, length=cfg.latent_steps, out_dim=cfg.tokenizer.latent_dim,
                                     uses_force=True, load_image_weights=load_image_weights)


class RdpPolicy(Policy):
    name = "rdp"

    def __init__(self, model: RdpModel, norms: NormalizerSet, meta: dict[str, Any], *, cell: Any = None,
                 sampler: str | None = None, ddim_steps: int | None = None, seed: int = 0,
                 planner_threads: int | None = None) -> None:
        require_stages(meta, RDP_STAGES)
        self.model, self.cfg, self.spec, self.meta = model.eval(), model.cfg, model.spec, meta
        self.sampler = sampler or self.cfg.diffusion.sampler
        if self.sampler not in ("ddim", "ddpm"):
            raise ValueError(f"sampler must be 'ddim' or 'ddpm', got '{self.sampler}'")
        self.ddim_steps = ddim_steps or self.cfg.diffusion.ddim_steps
        self.seed, self.planner_threads = seed, planner_threads
        self.io = IoAdapter(self.spec, norms, history_steps=self.cfg.data.history_steps,
                            image_size=self.cfg.data.image_size, cell=cell, who="rdp")
        latent = norms.get("latent")
        if latent is None or latent.dim != self.cfg.tokenizer.latent_dim:
            raise CheckpointError("rdp checkpoint has no latent normaliser of the tokenizer's latent size")
        self._latent_norm = latent
        self.device = next(model.parameters()).device
        self.reset(seed)

    @property
    def requirements(self) -> PolicyRequirements:
        cams = self.spec.camera_order
        return PolicyRequirements(cameras=tuple(cams), image_size=tuple(self.cfg.data.image_size) if cams else None,
                                  image_history=1, history_steps=self.cfg.data.history_steps,
                                  act_hz=self.cfg.fast_hz)

    def reset(self, seed: int | None = None) -> None:
        self._gen = torch.Generator(device=self.device).manual_seed(self.seed if seed is None else seed)
        self._active: Plan | None = None
        self._ctx: torch.Tensor | None = None

    def plan(self, slow_obs: SlowObservation) -> Plan:
        fn, qn = self.io.slow_arrays(slow_obs)
        z = diffusion_sample(self.model.planner, self.io.images(slow_obs), fn, qn, sampler=self.sampler,
                             steps=self.ddim_steps, generator=self._gen, threads=self.planner_threads)
        latents = self._latent_norm.denormalize(z)
        if not np.all(np.isfinite(latents)):
            raise ValueError("rdp.plan: the latent diffusion produced a non-finite latent chunk")
        steps = self.cfg.diffusion.train_steps if self.sampler == "ddpm" else self.ddim_steps
        return Plan(slow_obs.stamp, latents, {"skill": -1, "sampler": self.sampler, "steps": steps})

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        """Decode the latent chunk's step of this control time with the newest wrench (called at fast_hz)."""
        if plan is None or plan.payload is None:
            return self.io.hold(fast_obs)
        if plan is not self._active:
            lat = np.asarray(plan.payload, dtype=np.float64)
            shape = (self.cfg.latent_steps, self.cfg.tokenizer.latent_dim)
            if lat.shape != shape or not np.all(np.isfinite(lat)):
                raise ValueError(f"rdp.act: plan payload must be a finite {shape} latent chunk")
            with torch.inference_mode():
                zt = torch.from_numpy(self._latent_norm.normalize(lat)).float()[None].to(self.device)
                self._ctx = self.model.tokenizer.decoder.context_of(zt)
            self._active = plan
        assert self._ctx is not None
        f = self.io.wrench_now(fast_obs)
        i = chunk_index(plan.stamp, fast_obs.stamp, self.spec.control_hz)
        if i >= self.cfg.data.horizon:  # the latent chunk is used up before the next plan: stand still
            hold = self.io.hold(fast_obs)
            return hold
        with torch.inference_mode():
            out = self.model.tokenizer.decoder.from_context(
                self._ctx, torch.tensor([[i]], device=self.device),
                torch.from_numpy(f).float()[None, None].to(self.device))
        return self.io.action(out[0, 0].double().cpu().numpy())


def load_trained(checkpoint: str | Path, device: str | torch.device = "cpu"
                 ) -> tuple[RdpModel, NormalizerSet, dict[str, Any]]:
    return load_model(checkpoint, ("rdp",), RdpConfig,
                      lambda cfg, spec: RdpModel(cfg, spec, load_image_weights=False), device=device,
                      what="an RDP")


def load_policy(cell: Any, checkpoint: str | Path | None, **options: Any) -> RdpPolicy:
    return build_policy(cell, checkpoint, options, name="rdp", config_file="rdp", load=load_trained,
                        policy_cls=RdpPolicy)
