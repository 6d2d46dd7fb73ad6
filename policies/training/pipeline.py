"""``dpaftg train``: load episodes, fit normalisers, run the stages in order (or one), write checkpoints.

After every stage the checkpoint directory ``out`` holds a loadable checkpoint (``config.json`` +
``model.safetensors``) listing the stages done, the loss history and a loss-curve plot per stage
(``plots/<stage>.png``). Each stage also keeps a per-epoch state under ``out/state/<stage>/`` so that
``resume=True`` continues an interrupted stage where it stopped and skips the finished ones.
"""

from __future__ import annotations

import json
import os
import random
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dpaftg_ctrl.policies.checkpoint import read_checkpoint, stored_config, write_checkpoint
from dpaftg_ctrl.policies.config import DpaftgConfig
from dpaftg_ctrl.policies.data.episodes import DatasetSpec, EpisodeArrays, load_episodes, split_episodes
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet, fit_normalizers
from dpaftg_ctrl.policies.model import DpaftgModel
from dpaftg_ctrl.policies.training.logs import TrainingLog, active_log, training_log
from dpaftg_ctrl.policies.training.stages import STAGES, StageData, train_motion, train_planner, train_vqvae
from dpaftg_ctrl.policies.training.trainer import is_main_process, world

__all__ = ["checkpoint_meta", "run_training", "setup_distributed"]

STAGE_FNS = {"vqvae": train_vqvae, "planner": train_planner, "motion": train_motion}

# The stage whose part of the model each ablation changes. Retraining that stage by name on a trained
# checkpoint may switch the ablation on: the ablated model then keeps the full method's other stages, weight
# for weight, and differs from it in the ablated part only (``--stage motion --set ablation.no_force=true``).
# ``fixed_skill`` drops the planner and trains nothing; ``no_vq`` changes the VQ-VAE, so every stage retrains.
ABLATION_STAGE = {"no_force": "motion", "no_transfer": "motion", "fixed_skill": "planner", "no_vq": "vqvae"}

# Keys of the ``data`` section that one stage alone reads: the images are the planner's input only, so a
# retrained planner may see them at another resolution while the VQ-VAE and pi_motion stay as they were.
STAGE_DATA_KEYS = {"data.image_size": "planner"}


def setup_distributed(device: str) -> torch.device:
    """Under torchrun (WORLD_SIZE > 1) join the process group; each rank takes the GPU of its LOCAL_RANK."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        torch.distributed.init_process_group(backend)
        if device.startswith("cuda"):
            local = int(os.environ.get("LOCAL_RANK", "0"))
            torch.cuda.set_device(local)
            return torch.device("cuda", local)
    return torch.device(device)


def seed_everything(seed: int) -> torch.Generator:
    rank, _ = world()
    random.seed(seed + rank)
    torch.manual_seed(seed + rank)
    return torch.Generator().manual_seed(seed + rank)


def checkpoint_meta(cfg: DpaftgConfig, spec: DatasetSpec, norms: NormalizerSet, extra: dict[str, Any]
                    ) -> dict[str, Any]:
    return {"policy": "dpaftg", "config": cfg.model_dump(mode="json"), "normalizers": norms.to_dict(),
            "dataset": spec.to_dict(), **extra}


def config_differences(kept: dict[str, Any], new: dict[str, Any], retrained: Sequence[str] = ()) -> list[str]:
    """The dotted keys where ``new`` differs from the checkpoint's config ``kept``, leaving out the sections of
    the ``retrained`` stages (and ``device``): retraining pi_motion with more epochs keeps the VQ-VAE and
    planner it was given, and the checkpoint then records the config it was trained with."""
    skip = {"device", *retrained}

    def walk(a: Any, b: Any, prefix: str) -> list[str]:
        if isinstance(a, dict) and isinstance(b, dict):
            return [d for k in sorted(set(a) | set(b)) if (prefix or k not in skip)
                    for d in walk(a.get(k), b.get(k), f"{prefix}{k}.")]
        return [] if a == b else [prefix.rstrip(".")]

    ablated = {f"ablation.{key}" for key, stage in ABLATION_STAGE.items() if stage in retrained}
    own = {key for key, stage in STAGE_DATA_KEYS.items() if stage in retrained}
    return [d for d in walk(kept, new, "") if d not in ablated | own]


def _kept_tensors(model: DpaftgModel, tensors: dict[str, torch.Tensor], retrained: Sequence[str],
                  reinit: bool = False) -> dict[str, torch.Tensor]:
    """The stored weights a run starts from. A named pi_motion stage makes its weights again (from the decoder,
    or from scratch under ``no_transfer``), so it starts from the model's own initialisation, whatever shape
    the stored pi_motion had (``no_force`` reads fewer inputs); a dropped planner leaves its weights behind.
    A named planner (or, with ``reinit``, VQ-VAE) starts from the model's own initialisation when ``reinit``
    or its shapes differ from the stored ones."""
    own = model.state_dict()
    kept = {k: v for k, v in tensors.items() if not (k.startswith("planner.") and model.planner is None)}
    if "motion" in retrained:
        kept = {k: v for k, v in kept.items() if not k.startswith("motion.")}
        kept.update({k: v for k, v in own.items() if k.startswith("motion.")})
    if "planner" in retrained and model.planner is not None:
        # A planner whose config changed its shapes (``planner.joint_history``, the encoder's widths) cannot
        # continue from the stored one: it starts from its own initialisation. Same shapes: it continues.
        mine = {k: v for k, v in own.items() if k.startswith("planner.")}
        if reinit or any(k not in kept or kept[k].shape != v.shape for k, v in mine.items()):
            kept = {k: v for k, v in kept.items() if not k.startswith("planner.")}
            kept.update(mine)
    if "vqvae" in retrained and reinit:
        kept.update({k: v for k, v in own.items() if k.startswith("vqvae.")})
    return kept


def _drop_planner(extra: dict[str, Any], cfg: DpaftgConfig) -> None:
    """A fixed-skill ablation made from a trained checkpoint: no planner; ``most_used`` is read from the usage
    of the codebook over the training windows that the VQ-VAE stage recorded."""
    extra["stages_done"] = [s for s in extra["stages_done"] if s != "planner"]
    for key in ("history", "stage_info"):
        extra[key].pop("planner", None)
    if cfg.ablation.fixed_skill == "most_used" and "fixed_skill" not in extra:
        extra["fixed_skill"] = most_used_code(extra["stage_info"].get("vqvae", {}))


def most_used_code(vqvae_info: dict[str, Any]) -> int:
    """The code the VQ-VAE stage's training windows snap to most often (``fixed_skill: most_used``)."""
    counts = vqvae_info.get("codebook_usage", {}).get("counts")
    if counts is None:
        raise ValueError("ablation.fixed_skill=most_used needs the VQ-VAE's codebook usage, which this "
                         "checkpoint did not record; name a code instead")
    return int(np.argmax(counts))


def _save(out: Path, model: DpaftgModel, meta: dict[str, Any]) -> None:
    """The loadable checkpoint and its loss history (the main process only writes)."""
    if is_main_process():
        write_checkpoint(out, model.state_dict(), meta)
        (out / "history.json").write_text(json.dumps(meta["history"], indent=1))


def plot_history(history: dict[str, list[float]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, values in sorted(history.items()):
        if key.endswith("loss") and values:
            ax.plot(np.arange(1, len(values) + 1), values, label=key)
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_training(cfg: DpaftgConfig, data: str | Path | tuple[DatasetSpec, list[EpisodeArrays]], out: str | Path, *,
                 stages: Sequence[str] = STAGES, resume: bool = False, device: str | None = None,
                 progress: bool = True, log: TrainingLog | None = None, reinit: bool = False) -> dict[str, Any]:
    """Train ``stages`` (in pipeline order) and return the checkpoint metadata written to ``out``.

    ``log``: an optional training log (``training.logs.TensorBoardLog``) fed every step, epoch and stage.
    ``reinit``: named stages of an existing checkpoint start from their own initialisation, not its weights."""
    with training_log(log if is_main_process() else None):
        return _run_training(cfg, data, out, stages=stages, resume=resume, device=device, progress=progress,
                             reinit=reinit)


def _run_training(cfg: DpaftgConfig, data: str | Path | tuple[DatasetSpec, list[EpisodeArrays]], out: str | Path,
                  *, stages: Sequence[str], resume: bool, device: str | None, progress: bool,
                  reinit: bool = False) -> dict[str, Any]:
    unknown = sorted(set(stages) - set(STAGES))
    if unknown:
        raise ValueError(f"unknown stage(s) {unknown}; stages: {list(STAGES)}")
    if device is not None:
        cfg = cfg.model_copy(update={"device": device})
    dev = setup_distributed(cfg.device)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    out = Path(out)
    gen = seed_everything(cfg.seed)
    if isinstance(data, str | Path):
        spec, episodes = load_episodes(data, cameras=cfg.data.cameras, image_size=cfg.data.image_size,
                                       with_images=cfg.ablation.fixed_skill is None,
                                       successful_only=cfg.data.episodes == "successful")
    else:
        spec, episodes = data
    train_eps, val_eps = split_episodes(episodes, cfg.data.val_fraction, cfg.seed)
    def stage_split(stage: str) -> tuple[list, list]:
        if stage in cfg.data.disturbed_for:
            return train_eps, val_eps
        return [e for e in train_eps if not e.disturbed], [e for e in val_eps if not e.disturbed]

    for stage in STAGES:
        if not stage_split(stage)[0]:
            raise ValueError(f"every training demonstration was recorded under a command disturbance; stage "
                             f"'{stage}' learns from undisturbed ones only (data.disturbed_for)")
    model = DpaftgModel(cfg, spec).to(dev)
    extra: dict[str, Any] = {"stages_done": [], "history": {}, "stage_info": {},
                             "episodes": {"train": [e.name for e in train_eps], "val": [e.name for e in val_eps]}}
    norms = fit_normalizers(stage_split("vqvae")[0])
    if (out / "config.json").is_file() and (resume or set(stages) != set(STAGES)):
        meta, tensors = read_checkpoint(out, "dpaftg", dev)
        retrained = () if resume else tuple(stages)
        kept_cfg = stored_config(DpaftgConfig, meta["config"])
        differs = config_differences(kept_cfg, cfg.model_dump(mode="json"), retrained)
        stored_spec = dict(meta["dataset"])
        if model.planner is None:  # fixed skill: the cameras were the planner's only
            stored_spec["camera_order"] = spec.to_dict()["camera_order"]
        if differs or stored_spec != spec.to_dict():
            what = f"config ({', '.join(differs)})" if differs else "dataset"
            raise ValueError(f"{out} holds a checkpoint of another {what}; use a new --out directory"
                             + (" (a named stage may change only its own section)" if differs and retrained else ""))
        from dpaftg_ctrl.policies.checkpoint import check_state

        check_state(model, _kept_tensors(model, tensors, retrained, reinit and not resume), str(out))
        norms = NormalizerSet.from_dict(meta["normalizers"])
        extra.update({k: meta[k] for k in ("stages_done", "history", "stage_info", "fixed_skill") if k in meta})
        if model.planner is None and "planner" in extra["stages_done"]:
            _drop_planner(extra, cfg)
            _save(out, model, checkpoint_meta(cfg, spec, norms, extra))
    wanted = [s for s in STAGES if s in stages]
    if model.planner is None and "planner" in wanted:
        wanted.remove("planner")  # fixed-skill ablation: no task selection to train
    for name in wanted:
        stage_data = StageData(spec, *stage_split(name), norms)
        if resume and name in extra["stages_done"]:
            continue
        for prev in STAGES[:STAGES.index(name)]:
            if prev not in extra["stages_done"] and not (prev == "planner" and model.planner is None):
                raise ValueError(f"stage '{name}' needs stage '{prev}' first (done: {extra['stages_done']})")
        if name == "planner" and cfg.planner.targets == "executor" and "motion" not in extra["stages_done"]:
            raise ValueError("planner.targets=executor picks each window's code with the trained pi_motion: "
                             "train pi_motion first (all three stages with targets=encoder, then this planner "
                             "with --stage planner --reinit)")
        fn = STAGE_FNS[name]
        result, info = fn(model, stage_data, cfg, dev, gen, state_dir=out / "state" / name, resume=resume,
                          progress=progress)
        extra["history"][name] = result.history
        extra["stage_info"][name] = {**info, "epochs": result.epochs, "minutes": result.minutes,
                                     "stopped": result.stopped}
        if name not in extra["stages_done"]:
            extra["stages_done"].append(name)
        if name == "vqvae":  # the planner's targets and pi_motion's start come from this VQ-VAE: older ones are stale
            extra["stages_done"] = ["vqvae"]
        stage_log = active_log()
        if stage_log is not None:
            stage_log.on_stage(name, extra["stage_info"][name], result.epochs)
        if name == "vqvae" and cfg.ablation.fixed_skill == "most_used":
            extra["fixed_skill"] = most_used_code(info)
        _save(out, model, checkpoint_meta(cfg, spec, norms, extra))
        if is_main_process():
            plot_history(result.history, out / "plots" / f"{name}.png", f"DPA-FTG {name}")
    return checkpoint_meta(cfg, spec, norms, extra)
