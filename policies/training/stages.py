"""The three DPA-FTG training stages, in order: VQ-VAE skill codebook, task planner, motion policy.

Each takes the model, the prepared data and a torch generator, trains its part with ``train_loop`` and
returns the stage's history and figures (e.g. codebook usage over the whole dataset).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from dpaftg_ctrl.policies.config import DpaftgConfig
from dpaftg_ctrl.policies.data.episodes import DatasetSpec, EpisodeArrays
from dpaftg_ctrl.policies.data.normalizer import Normalizer, NormalizerSet
from dpaftg_ctrl.policies.data.windows import (
    SlowContexts,
    WindowSet,
    build_slow_contexts,
    build_windows,
    normalised_rows,
)
from dpaftg_ctrl.policies.model import DpaftgModel
from dpaftg_ctrl.policies.training.trainer import StageResult, train_loop
from dpaftg_ctrl.policies.vqvae import codebook_usage

__all__ = ["STAGES", "StageData", "fast_inputs", "motion_loss", "train_motion", "train_planner", "train_vqvae",
           "window_latents"]

STAGES = ("vqvae", "planner", "motion")


@dataclass
class StageData:
    spec: DatasetSpec
    train: list[EpisodeArrays]
    val: list[EpisodeArrays]
    norms: NormalizerSet


def _to(x: torch.Tensor, device: torch.device) -> torch.Tensor:
    return x.to(device, non_blocking=True)


# -- stage 1 ------------------------------------------------------------------------------------------
def train_vqvae(model: DpaftgModel, data: StageData, cfg: DpaftgConfig, device: torch.device,
                gen: torch.Generator, *, state_dir: Path | None, resume: bool, progress: bool
                ) -> tuple[StageResult, dict[str, Any]]:
    v, vq = cfg.vqvae, model.vqvae
    horizon, stride = cfg.data.horizon, cfg.data.window_stride
    tr = build_windows(data.train, data.norms, horizon, stride)
    va = build_windows(data.val, data.norms, horizon, stride) if data.val else None
    resuming = resume and state_dir is not None and (state_dir / "state.json").is_file()
    if vq.quantize and v.kmeans_init and not resuming:
        pick = torch.randperm(len(tr), generator=gen)[:8192]
        with torch.no_grad():
            z = vq.encode(_to(tr.act[pick], device), _to(tr.force[pick], device))
        vq.codebook.init_from(z, v.kmeans_iters, v.train.batch_size, gen if device.type == "cpu" else None)

    def step_on(ws: WindowSet) -> Any:
        def step(idx: torch.Tensor) -> dict[str, torch.Tensor]:
            return vq(_to(ws.act[idx], device), _to(ws.force[idx], device), force_weight=v.force_weight,
                      commitment=v.commitment, drift_weight=v.drift_weight)
        return step

    restarts = [0]

    def after(global_step: int, out: dict[str, torch.Tensor]) -> None:
        if vq.quantize and global_step % v.restart_every == 0:
            restarts[0] += vq.codebook.restart_dead(out["z_e"], v.dead_code_threshold,
                                                    gen if device.type == "cpu" else None)

    result = train_loop("vqvae", vq, vq.parameters(), step_on(tr), len(tr), cfg=v.train, generator=gen,
                        val_step=step_on(va) if va else None, n_val=len(va) if va else 0, state_dir=state_dir,
                        resume=resume, progress=progress, after_step=after)
    vq.eval()
    info: dict[str, Any] = {"codebook_usage": codebook_usage(vq, tr.act, tr.force), "dead_code_restarts": restarts[0],
                            "train_windows": len(tr)}
    if va:
        info["codebook_usage_val"] = codebook_usage(vq, va.act, va.force)
    return result, info


def _gathered_windows(episodes: list[EpisodeArrays], norms: NormalizerSet, starts: torch.Tensor,
                      episode_idx: torch.Tensor, horizon: int) -> WindowSet:
    """The normalised rows of the windows starting at ``starts`` (N, L) of ``episode_idx`` (N,), flattened to
    N L windows of ``horizon`` steps."""
    rows = [normalised_rows(ep, norms) for ep in episodes]
    flat = starts.reshape(len(starts), -1)
    parts: dict[str, list[np.ndarray]] = {"act": [], "force": [], "q": [], "qd": []}
    for e, s_row in zip(episode_idx.tolist(), flat.tolist(), strict=True):
        idx = np.asarray(s_row)[:, None] + np.arange(horizon)[None, :]
        for key, chunks in parts.items():
            chunks.append(rows[e][key][idx])
    cat = {k: torch.from_numpy(np.concatenate(v)) for k, v in parts.items()}
    return WindowSet(cat["act"], cat["force"], cat["q"], cat["qd"],
                     episode_idx.repeat_interleave(flat.shape[1]), flat.reshape(-1))


@torch.no_grad()
def window_latents(model: DpaftgModel, episodes: list[EpisodeArrays], norms: NormalizerSet, starts: torch.Tensor,
                   episode_idx: torch.Tensor, *, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Latents (and code indices) of the skill windows starting at ``starts`` (N, L) of ``episode_idx`` (N,)."""
    model.vqvae.eval()
    ws = _gathered_windows(episodes, norms, starts, episode_idx, model.cfg.data.horizon)
    zs, ids = [], []
    for s in range(0, len(ws), 4096):
        z, i = model.vqvae.latents(_to(ws.act[s:s + 4096], device), _to(ws.force[s:s + 4096], device))
        zs.append(z.cpu())
        ids.append(i.cpu())
    shape = starts.reshape(len(starts), -1).shape
    return torch.cat(zs).reshape(*shape, -1), torch.cat(ids).reshape(shape)


@torch.no_grad()
def executor_latents(model: DpaftgModel, episodes: list[EpisodeArrays], norms: NormalizerSet, starts: torch.Tensor,
                     episode_idx: torch.Tensor, *, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """The code (and its latent) under which the trained pi_motion, teacher-forced from a fresh plan on each
    window's own forces and joints, comes closest to the demonstrator's actions (normalised MSE).

    The VQ-VAE's code says what a window looked like; this says which skill makes the executor do it. They
    differ where pi_motion reads a code through q: a code that the encoder gives an entry near the edge and
    a stroke under it is decoded by pi_motion as whichever the joints suggest (docs/learning.md item 49)."""
    motion = model.motion
    motion.eval()
    horizon = model.cfg.data.horizon
    codebook = model.vqvae.codebook.embed.detach().to(device)
    ws = _gathered_windows(episodes, norms, starts, episode_idx, horizon)
    fast = fast_inputs(model, ws)
    ids = []
    for s in range(0, len(ws), 1024):
        f, a = _to(fast[s:s + 1024], device), _to(ws.act[s:s + 1024], device)
        err = torch.empty(f.shape[0], len(codebook), device=device)
        for k in range(len(codebook)):
            pred, _ = motion(codebook[k].expand(f.shape[0], horizon, -1), f)
            err[:, k] = ((pred - a) ** 2).mean(dim=(1, 2))
        ids.append(err.argmin(dim=1).cpu())
    shape = starts.reshape(len(starts), -1).shape
    idx_all = torch.cat(ids)
    return codebook.cpu()[idx_all].reshape(*shape, -1), idx_all.reshape(shape)


# -- stage 2 ------------------------------------------------------------------------------------------
def _contexts(data: StageData, cfg: DpaftgConfig, episodes: list[EpisodeArrays]) -> SlowContexts:
    return build_slow_contexts(episodes, data.spec, data.norms, horizon=cfg.data.horizon,
                               history_steps=cfg.data.history_steps, latent_horizon=cfg.planner.latent_horizon,
                               lead_steps=cfg.planner.lead_steps, history_stride=cfg.data.history_stride)


def train_planner(model: DpaftgModel, data: StageData, cfg: DpaftgConfig, device: torch.device,
                  gen: torch.Generator, *, state_dir: Path | None, resume: bool, progress: bool
                  ) -> tuple[StageResult, dict[str, Any]]:
    planner = model.planner
    assert planner is not None
    sets = {"train": _contexts(data, cfg, data.train)}
    if data.val:
        sets["val"] = _contexts(data, cfg, data.val)
    targets: dict[str, torch.Tensor] = {}
    agree: dict[str, float] = {}
    for key, ctx in sets.items():
        eps = data.train if key == "train" else data.val
        targets[key], enc_ids = window_latents(model, eps, data.norms, ctx.target_starts, ctx.episode, device=device)
        if cfg.planner.targets == "executor":
            targets[key], exe_ids = executor_latents(model, eps, data.norms, ctx.target_starts, ctx.episode,
                                                     device=device)
            agree[key] = float((exe_ids == enc_ids).float().mean())
    flat = targets["train"].reshape(-1, targets["train"].shape[-1]).numpy()
    latent_norm = Normalizer.fit(flat)
    data.norms["latent"] = latent_norm
    for key, tgt in targets.items():
        targets[key] = latent_norm.torch_normalize(tgt.double()).float()
    feats: dict[str, torch.Tensor | None] = {k: None for k in sets}
    if planner.encoder.frozen and planner.encoder.cameras:  # frozen backbone: features once per frame
        planner.encoder.eval()
        for key, ctx in sets.items():
            with torch.no_grad():
                feats[key] = torch.cat([planner.encoder.image_features(_to(ctx.images[s:s + 64], device)).cpu()
                                        for s in range(0, len(ctx), 64)])

    def step_on(key: str) -> Any:
        ctx, tgt, ft = sets[key], targets[key], feats[key]

        def step(idx: torch.Tensor) -> dict[str, torch.Tensor]:
            cond = planner.condition(None if ft is not None else _to(ctx.images[idx], device),
                                     _to(ctx.force_hist[idx], device), _to(ctx.q_hist[idx], device),
                                     None if ft is None else _to(ft[idx], device))
            return {"loss": planner.loss(cond, _to(tgt[idx], device))}
        return step

    result = train_loop("planner", planner, planner.parameters(), step_on("train"), len(sets["train"]),
                        cfg=cfg.planner.train, generator=gen, val_step=step_on("val") if "val" in sets else None,
                        n_val=len(sets["val"]) if "val" in sets else 0, state_dir=state_dir, resume=resume,
                        progress=progress)
    info: dict[str, Any] = {"planner_samples": len(sets["train"]), "targets": cfg.planner.targets}
    if agree:
        info["executor_code_agreement"] = agree  # fraction of samples whose executor code is the encoder's
    return result, info


# -- stage 3 ------------------------------------------------------------------------------------------
def _motion_set(model: DpaftgModel, data: StageData, cfg: DpaftgConfig, episodes: list[EpisodeArrays],
                device: torch.device) -> tuple[WindowSet, torch.Tensor, torch.Tensor]:
    """Sequences of W skill windows, their per-step latents (N, W H, D_z) and fast inputs (N, W H, fast_dim)."""
    h = cfg.data.horizon
    w = 1 if cfg.motion.hidden_reset == "plan" else cfg.motion.sequence_windows
    ws = build_windows(episodes, data.norms, w * h, cfg.data.window_stride)
    starts = ws.start[:, None] + h * torch.arange(w)[None, :]
    z, _ = window_latents(model, episodes, data.norms, starts, ws.episode, device=device)
    return ws, z.repeat_interleave(h, dim=1), fast_inputs(model, ws)


def fast_inputs(model: DpaftgModel, ws: WindowSet) -> torch.Tensor:
    """pi_motion's inputs for every step of the windows, in its order: [F_t (unless no_force), q_t, qdot_t]."""
    parts = ([ws.force] if model.dims.use_force_fast else []) + [ws.q, ws.qd]
    return torch.cat(parts, dim=-1)


def motion_loss(pred: torch.Tensor, target: torch.Tensor, horizon: int, drift_weight: float
                ) -> dict[str, torch.Tensor]:
    """Per-step MSE, plus ``drift_weight`` times the MSE of each plan window's mean action (N, W H, A)."""
    step = F.mse_loss(pred, target)
    if drift_weight <= 0.0:
        return {"loss": step}
    n, length, dim = pred.shape
    windows = (n, length // horizon, horizon, dim)
    drift = F.mse_loss(pred.reshape(windows).mean(dim=2), target.reshape(windows).mean(dim=2))
    return {"loss": step + drift_weight * drift, "step": step.detach(), "drift": drift.detach()}


def train_motion(model: DpaftgModel, data: StageData, cfg: DpaftgConfig, device: torch.device,
                 gen: torch.Generator, *, state_dir: Path | None, resume: bool, progress: bool
                 ) -> tuple[StageResult, dict[str, Any]]:
    motion = model.motion
    resuming = resume and state_dir is not None and (state_dir / "state.json").is_file()
    if not cfg.ablation.no_transfer and not resuming:
        motion.transfer_from(model.vqvae.decoder)
    sets = {"train": _motion_set(model, data, cfg, data.train, device)}
    if data.val:
        sets["val"] = _motion_set(model, data, cfg, data.val, device)

    def step_on(key: str) -> Any:
        ws, z, fast = sets[key]

        def step(idx: torch.Tensor) -> dict[str, torch.Tensor]:
            pred, _ = motion(_to(z[idx], device), _to(fast[idx], device))
            return motion_loss(pred, _to(ws.act[idx], device), cfg.data.horizon, cfg.motion.drift_weight)
        return step

    result = train_loop("motion", motion, motion.parameters(), step_on("train"), len(sets["train"][0]),
                        cfg=cfg.motion.train, generator=gen, val_step=step_on("val") if "val" in sets else None,
                        n_val=len(sets["val"][0]) if "val" in sets else 0, state_dir=state_dir, resume=resume,
                        progress=progress)
    return result, {"motion_sequences": len(sets["train"][0]), "transferred": not cfg.ablation.no_transfer}
