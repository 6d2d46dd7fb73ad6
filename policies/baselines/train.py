"""Training of the baselines with the learning stack's pieces: episodes, normalisers, windows and slow contexts,
the trainer loop (AdamW, cosine schedule, resumable per-epoch state, tqdm, DDP), the checkpoint format.

Stages: DP / DP with force ``diffusion``; RDP ``tokenizer`` then ``diffusion`` (on the frozen tokenizer's
latents); BC ``bc``. After each stage ``out`` holds a loadable checkpoint listing the stages done, the loss
history (``history.json``) and a loss plot per stage (``plots/<stage>.png``). ``resume=True`` skips the
finished stages and continues an interrupted one from its per-epoch state.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dpaftg_ctrl.policies.baselines.bc import BC_STAGES, BcNet
from dpaftg_ctrl.policies.baselines.config import BaselineConfig, BcConfig, DiffusionPolicyConfig, RdpConfig
from dpaftg_ctrl.policies.baselines.diffusion_policy import DP_STAGES, ChunkDiffusionModel
from dpaftg_ctrl.policies.baselines.rdp import RDP_STAGES, RdpModel
from dpaftg_ctrl.policies.checkpoint import check_state, read_checkpoint, stored_config, write_checkpoint
from dpaftg_ctrl.policies.data.episodes import DatasetSpec, EpisodeArrays, load_episodes, split_episodes
from dpaftg_ctrl.policies.data.normalizer import Normalizer, NormalizerSet, fit_normalizers
from dpaftg_ctrl.policies.data.windows import SlowContexts, build_slow_contexts, build_windows, normalised_rows
from dpaftg_ctrl.policies.planner import TaskPlanner
from dpaftg_ctrl.policies.training.logs import TrainingLog, active_log, training_log
from dpaftg_ctrl.policies.training.pipeline import plot_history, seed_everything, setup_distributed
from dpaftg_ctrl.policies.training.stages import StageData
from dpaftg_ctrl.policies.training.trainer import StageResult, is_main_process, train_loop

__all__ = ["STAGES_OF", "ChunkSamples", "build_model", "chunk_samples", "train_baseline"]

STAGES_OF: dict[str, tuple[str, ...]] = {"dp": DP_STAGES, "dp_force": DP_STAGES, "rdp": RDP_STAGES, "bc": BC_STAGES}
StageFn = Callable[..., tuple[StageResult, dict[str, Any]]]


def build_model(cfg: BaselineConfig, spec: DatasetSpec) -> nn.Module:
    if isinstance(cfg, DiffusionPolicyConfig):
        return ChunkDiffusionModel(cfg, spec)
    if isinstance(cfg, RdpConfig):
        return RdpModel(cfg, spec)
    return BcNet(cfg, spec)


def _to(x: torch.Tensor, device: torch.device) -> torch.Tensor:
    return x.to(device, non_blocking=True)


# -- samples ---------------------------------------------------------------------------------------------
@dataclass
class ChunkSamples:
    """One sample per planner step: its slow context and the normalised rows of the chunk that follows."""

    ctx: SlowContexts
    chunks: torch.Tensor  # (N, L, A + G) [actions, gripper widths] from the observation row on
    forces: torch.Tensor  # (N, L, 6 S) the wrench of the same rows

    def __len__(self) -> int:
        return len(self.ctx)


def chunk_samples(episodes: list[EpisodeArrays], spec: DatasetSpec, norms: NormalizerSet, *, horizon: int,
                  history_steps: int) -> ChunkSamples:
    """Chunks past an episode's end repeat its last row (as Diffusion Policy pads)."""
    ctx = build_slow_contexts(episodes, spec, norms, horizon=1, history_steps=history_steps, latent_horizon=1)
    rows = [normalised_rows(ep, norms) for ep in episodes]
    chunks, forces = [], []
    for e, i in zip(ctx.episode.tolist(), ctx.row.tolist(), strict=True):
        idx = np.minimum(i + np.arange(horizon), len(episodes[e]) - 1)
        chunks.append(rows[e]["act"][idx])
        forces.append(rows[e]["force"][idx])
    return ChunkSamples(ctx, torch.from_numpy(np.stack(chunks)), torch.from_numpy(np.stack(forces)))


def _frozen_features(planner: TaskPlanner, ctx: SlowContexts, device: torch.device) -> torch.Tensor | None:
    """Backbone features once per sample when the ResNet is frozen (as the DPA-FTG planner stage does)."""
    enc = planner.encoder
    if not (enc.frozen and enc.cameras):
        return None
    enc.eval()
    with torch.no_grad():
        return torch.cat([enc.image_features(_to(ctx.images[s:s + 64], device)).cpu()
                          for s in range(0, len(ctx), 64)])


def _diffusion_stage(planner: TaskPlanner, sets: dict[str, tuple[SlowContexts, torch.Tensor]], cfg: Any,
                     device: torch.device, gen: torch.Generator, *, state_dir: Path | None, resume: bool,
                     progress: bool) -> StageResult:
    """DDPM noise-prediction training of ``planner`` on (slow context, normalised target sequence) pairs."""
    feats = {k: _frozen_features(planner, ctx, device) for k, (ctx, _) in sets.items()}

    def step_on(key: str) -> Callable[[torch.Tensor], dict[str, torch.Tensor]]:
        ctx, target = sets[key]
        ft = feats[key]

        def step(idx: torch.Tensor) -> dict[str, torch.Tensor]:
            cond = planner.condition(None if ft is not None else _to(ctx.images[idx], device),
                                     _to(ctx.force_hist[idx], device), _to(ctx.q_hist[idx], device),
                                     None if ft is None else _to(ft[idx], device))
            return {"loss": planner.loss(cond, _to(target[idx], device))}
        return step

    return train_loop("diffusion", planner, planner.parameters(), step_on("train"), len(sets["train"][0]),
                      cfg=cfg.diffusion.train, generator=gen, val_step=step_on("val") if "val" in sets else None,
                      n_val=len(sets["val"][0]) if "val" in sets else 0, state_dir=state_dir, resume=resume,
                      progress=progress)


def _chunk_sets(data: StageData, cfg: Any) -> dict[str, ChunkSamples]:
    out = {"train": chunk_samples(data.train, data.spec, data.norms, horizon=cfg.data.horizon,
                                  history_steps=cfg.data.history_steps)}
    if data.val:
        out["val"] = chunk_samples(data.val, data.spec, data.norms, horizon=cfg.data.horizon,
                                   history_steps=cfg.data.history_steps)
    return out


# -- DP ----------------------------------------------------------------------------------------------------
def train_dp_diffusion(model: ChunkDiffusionModel, data: StageData, cfg: DiffusionPolicyConfig,
                       device: torch.device, gen: torch.Generator, *, state_dir: Path | None, resume: bool,
                       progress: bool) -> tuple[StageResult, dict[str, Any]]:
    sets = {k: (s.ctx, s.chunks) for k, s in _chunk_sets(data, cfg).items()}
    result = _diffusion_stage(model.planner, sets, cfg, device, gen, state_dir=state_dir, resume=resume,
                                  progress=progress)
    return result, {"samples": len(sets["train"][0]), "chunk_steps": cfg.data.horizon, "force": cfg.uses_force}


# -- RDP ---------------------------------------------------------------------------------------------------
def train_rdp_tokenizer(model: RdpModel, data: StageData, cfg: RdpConfig, device: torch.device,
                        gen: torch.Generator, *, state_dir: Path | None, resume: bool, progress: bool
                        ) -> tuple[StageResult, dict[str, Any]]:
    tok, t = model.tokenizer, cfg.tokenizer
    horizon = cfg.data.horizon
    sets = {"train": build_windows(data.train, data.norms, horizon, cfg.data.window_stride)}
    if data.val:
        sets["val"] = build_windows(data.val, data.norms, horizon, cfg.data.window_stride)

    def step_on(key: str) -> Callable[[torch.Tensor], dict[str, torch.Tensor]]:
        ws = sets[key]

        def step(idx: torch.Tensor) -> dict[str, torch.Tensor]:
            act, force = _to(ws.act[idx], device), _to(ws.force[idx], device)
            if tok.training and t.noise_force > 0:
                force = force + t.noise_force * torch.randn_like(force)
            rec, z = tok.reconstruct(act, force)
            rec_loss = F.mse_loss(rec, act)
            return {"loss": rec_loss + t.latent_reg * z.pow(2).mean(), "rec_action": rec_loss.detach()}
        return step

    result = train_loop("tokenizer", tok, tok.parameters(), step_on("train"), len(sets["train"]), cfg=t.train,
                        generator=gen, val_step=step_on("val") if "val" in sets else None,
                        n_val=len(sets["val"]) if "val" in sets else 0, state_dir=state_dir, resume=resume,
                        progress=progress)
    return result, {"windows": len(sets["train"]), "latent_steps": cfg.latent_steps}


@torch.no_grad()
def _encode(model: RdpModel, chunks: torch.Tensor, device: torch.device) -> torch.Tensor:
    model.tokenizer.eval()
    return torch.cat([model.tokenizer.encoder(_to(chunks[s:s + 4096], device)).cpu()
                      for s in range(0, chunks.shape[0], 4096)])


def train_rdp_diffusion(model: RdpModel, data: StageData, cfg: RdpConfig, device: torch.device,
                        gen: torch.Generator, *, state_dir: Path | None, resume: bool, progress: bool
                        ) -> tuple[StageResult, dict[str, Any]]:
    samples = _chunk_sets(data, cfg)
    latents = {k: _encode(model, s.chunks, device) for k, s in samples.items()}
    norm = Normalizer.fit(latents["train"].reshape(-1, cfg.tokenizer.latent_dim).numpy())
    data.norms["latent"] = norm
    sets = {k: (samples[k].ctx, norm.torch_normalize(z.double()).float()) for k, z in latents.items()}
    model.tokenizer.requires_grad_(False)
    try:
        result = _diffusion_stage(model.planner, sets, cfg, device, gen, state_dir=state_dir, resume=resume,
                                  progress=progress)
    finally:
        model.tokenizer.requires_grad_(True)
    return result, {"samples": len(sets["train"][0]), "latent_steps": cfg.latent_steps}


# -- BC ----------------------------------------------------------------------------------------------------
@dataclass
class BcSamples:
    fast: torch.Tensor  # (N, 6 S + 2 A) normalised [F_t, q_t, qdot_t]
    target: torch.Tensor  # (N, A + G)
    frame: torch.Tensor  # (N, C) index of the newest frame of each camera in ``images``
    images: torch.Tensor  # (M, C, 3, h, w) uint8, frames of all episodes (camera c at [:, c])

    def __len__(self) -> int:
        return int(self.fast.shape[0])


def bc_samples(episodes: list[EpisodeArrays], spec: DatasetSpec, norms: NormalizerSet, stride: int) -> BcSamples:
    """Every ``stride``-th control row once every camera has a frame, with the newest frame of each camera."""
    cams = spec.camera_order
    fast, target, frame, images = [], [], [], []
    offset = 0
    for ep in episodes:
        rows = normalised_rows(ep, norms)
        idx = np.arange(0, len(ep), stride)
        if cams:
            per_cam = np.stack([np.searchsorted(ep.frames_t[c], ep.t[idx] + 1e-9, side="right") - 1
                                for c in cams], axis=1)
            keep = (per_cam >= 0).all(axis=1)
            idx, per_cam = idx[keep], per_cam[keep]
            m = min(len(ep.frames[c]) for c in cams)
            images.append(np.stack([ep.frames[c][:m].transpose(0, 3, 1, 2) for c in cams], axis=1))
            frame.append(np.minimum(per_cam, m - 1) + offset)
            offset += m
        else:
            frame.append(np.zeros((len(idx), 0), dtype=np.int64))
        fast.append(np.concatenate([rows["force"][idx], rows["q"][idx], rows["qd"][idx]], axis=1))
        target.append(rows["act"][idx])
    imgs = (torch.from_numpy(np.concatenate(images)) if images else torch.zeros((0, 0, 3, 1, 1), dtype=torch.uint8))
    return BcSamples(torch.from_numpy(np.concatenate(fast)), torch.from_numpy(np.concatenate(target)),
                     torch.from_numpy(np.concatenate(frame)).long(), imgs)


def train_bc(model: BcNet, data: StageData, cfg: BcConfig, device: torch.device, gen: torch.Generator, *,
             state_dir: Path | None, resume: bool, progress: bool) -> tuple[StageResult, dict[str, Any]]:
    sets = {"train": bc_samples(data.train, data.spec, data.norms, cfg.data.window_stride)}
    if data.val:
        sets["val"] = bc_samples(data.val, data.spec, data.norms, cfg.data.window_stride)
    cams = len(data.spec.camera_order)
    enc = model.encoder
    backbone: dict[str, torch.Tensor | None] = {k: None for k in sets}
    if cams and enc.frozen:  # frozen ResNet: its features once per stored frame
        enc.eval()
        with torch.no_grad():
            for k, s in sets.items():
                backbone[k] = torch.cat([enc.image_features(_to(s.images[i:i + 64], device)).cpu()
                                         for i in range(0, s.images.shape[0], 64)])

    def step_on(key: str) -> Callable[[torch.Tensor], dict[str, torch.Tensor]]:
        s, bb = sets[key], backbone[key]

        def step(idx: torch.Tensor) -> dict[str, torch.Tensor]:
            if cams:
                fr = s.frame[idx]
                cam = torch.arange(cams)[None, :].expand_as(fr)
                if bb is not None:
                    feats = model.features(None, _to(bb[fr, cam], device))
                else:
                    feats = model.features(_to(s.images[fr, cam], device))
            else:
                feats = torch.zeros((len(idx), 0), device=device)
            pred = model(feats, _to(s.fast[idx], device))
            return {"loss": F.mse_loss(pred, _to(s.target[idx], device))}
        return step

    result = train_loop("bc", model, model.parameters(), step_on("train"), len(sets["train"]), cfg=cfg.train,
                        generator=gen, val_step=step_on("val") if "val" in sets else None,
                        n_val=len(sets["val"]) if "val" in sets else 0, state_dir=state_dir, resume=resume,
                        progress=progress)
    return result, {"samples": len(sets["train"])}


STAGE_FNS: dict[tuple[str, str], StageFn] = {
    ("dp", "diffusion"): train_dp_diffusion, ("dp_force", "diffusion"): train_dp_diffusion,
    ("rdp", "tokenizer"): train_rdp_tokenizer, ("rdp", "diffusion"): train_rdp_diffusion, ("bc", "bc"): train_bc}


# -- driver ------------------------------------------------------------------------------------------------
def _meta(cfg: BaselineConfig, spec: DatasetSpec, norms: NormalizerSet, extra: dict[str, Any]) -> dict[str, Any]:
    return {"policy": cfg.policy, "config": cfg.model_dump(mode="json"), "normalizers": norms.to_dict(),
            "dataset": spec.to_dict(), **extra}


def train_baseline(cfg: BaselineConfig, data: str | Path | tuple[DatasetSpec, list[EpisodeArrays]],
                   out: str | Path, *, resume: bool = False, device: str | None = None, progress: bool = True,
                   log: TrainingLog | None = None) -> dict[str, Any]:
    """Train every stage of ``cfg.policy`` in order; return the checkpoint metadata written to ``out``.
    ``log``: an optional training log (``training.logs.TensorBoardLog``)."""
    with training_log(log if is_main_process() else None):
        return _train_baseline(cfg, data, out, resume=resume, device=device, progress=progress)


def _train_baseline(cfg: BaselineConfig, data: str | Path | tuple[DatasetSpec, list[EpisodeArrays]],
                    out: str | Path, *, resume: bool, device: str | None, progress: bool) -> dict[str, Any]:
    if device is not None:
        cfg = cfg.model_copy(update={"device": device})
    dev = setup_distributed(cfg.device)
    out = Path(out)
    gen = seed_everything(cfg.seed)
    if isinstance(data, str | Path):
        spec, episodes = load_episodes(data, cameras=cfg.data.cameras, image_size=cfg.data.image_size,
                                       successful_only=cfg.data.episodes == "successful")
    else:
        spec, episodes = data
    train_eps, val_eps = split_episodes(episodes, cfg.data.val_fraction, cfg.seed)
    norms = fit_normalizers(train_eps)
    model = build_model(cfg, spec).to(dev)
    extra: dict[str, Any] = {"stages_done": [], "history": {}, "stage_info": {},
                             "episodes": {"train": [e.name for e in train_eps], "val": [e.name for e in val_eps]}}
    if resume and (out / "config.json").is_file():
        meta, tensors = read_checkpoint(out, cfg.policy, dev)
        if stored_config(type(cfg), meta["config"]) != cfg.model_dump(mode="json") or meta["dataset"] != spec.to_dict():
            raise ValueError(f"{out} holds a checkpoint of another config or dataset; use a new --out directory")
        check_state(model, tensors, str(out))
        norms = NormalizerSet.from_dict(meta["normalizers"])
        extra.update({k: meta[k] for k in ("stages_done", "history", "stage_info") if k in meta})
    stage_data = StageData(spec, train_eps, val_eps, norms)
    for name in STAGES_OF[cfg.policy]:
        if resume and name in extra["stages_done"]:
            continue
        fn = STAGE_FNS[(cfg.policy, name)]
        result, info = fn(model, stage_data, cfg, dev, gen, state_dir=out / "state" / name, resume=resume,
                          progress=progress)
        extra["history"][name] = result.history
        extra["stage_info"][name] = {**info, "epochs": result.epochs, "minutes": result.minutes,
                                     "stopped": result.stopped}
        if name not in extra["stages_done"]:
            extra["stages_done"].append(name)
        stage_log = active_log()
        if stage_log is not None:
            stage_log.on_stage(name, extra["stage_info"][name], result.epochs)
        if is_main_process():
            write_checkpoint(out, model.state_dict(), _meta(cfg, spec, norms, extra))
            plot_history(result.history, out / "plots" / f"{name}.png", f"{cfg.policy} {name}")
            (out / "history.json").write_text(json.dumps(extra["history"], indent=1))
    return _meta(cfg, spec, norms, extra)
