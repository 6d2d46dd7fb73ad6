"""A small, reusable trainer loop: shuffled index batches, AdamW, gradient clipping, per-epoch validation,
tqdm progress, resumable per-epoch state (safetensors + JSON), optional time budget, DDP by gradient all-reduce,
an optional exponential moving average of the weights (``TrainConfig.ema_power``), optional logs
(``training.logs``: TensorBoard) when the caller made one active.

Data stay as tensors; a stage supplies ``step(indices) -> {"loss": tensor, ...}`` that gathers its batch.
Under torchrun every rank takes its own shard of each epoch's permutation and gradients are averaged over
ranks before the optimiser step (the effect of DistributedDataParallel, without wrapping the modules, since
the stages call several sub-module methods per step).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dpaftg_ctrl.policies.config import TrainConfig
from dpaftg_ctrl.policies.training.logs import active_log

__all__ = ["StageResult", "WeightAverage", "is_main_process", "train_loop", "world"]

StepFn = Callable[[torch.Tensor], dict[str, torch.Tensor]]


def world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def is_main_process() -> bool:
    return world()[0] == 0


@dataclass
class StageResult:
    history: dict[str, list[float]] = field(default_factory=dict)  # per-epoch means; "val_*" for validation
    epochs: int = 0
    minutes: float = 0.0
    stopped: str = ""  # "" | "time budget"


class WeightAverage:
    """An exponential moving average of parameters, with Diffusion Policy's warm-up: after optimiser step s
    the decay is ``min(1 - (1 + s)^-power, max_decay)``, so the first steps' weights are soon forgotten."""

    def __init__(self, params: list[nn.Parameter], power: float, max_decay: float = 0.9999) -> None:
        self.params, self.power, self.max_decay = params, float(power), float(max_decay)
        self.shadow = [p.detach().clone() for p in params]

    def decay(self, step: int) -> float:
        return min(1.0 - (1.0 + step) ** -self.power, self.max_decay)

    @torch.no_grad()
    def update(self, step: int) -> None:
        """After optimiser step ``step`` (1 for the first)."""
        w = 1.0 - self.decay(step)
        for e, p in zip(self.shadow, self.params, strict=True):
            e.lerp_(p.detach(), w)

    @torch.no_grad()
    def swap(self) -> None:
        """Exchange the live weights and the average (twice: back as they were)."""
        for e, p in zip(self.shadow, self.params, strict=True):
            tmp = p.detach().clone()
            p.copy_(e)
            e.copy_(tmp)


def _save_state(path: Path, module: nn.Module, opt: torch.optim.Optimizer, gen: torch.Generator,
                result: StageResult, *, ema: WeightAverage | None = None) -> None:
    from safetensors.torch import save_file

    path.mkdir(parents=True, exist_ok=True)
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    osd = opt.state_dict()
    scalars: dict[str, dict[str, float]] = {}
    for pid, st in osd["state"].items():
        for name, val in st.items():
            if torch.is_tensor(val) and val.ndim > 0:
                tensors[f"optim.{pid}.{name}"] = val.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(pid), {})[name] = float(val)
    tensors["rng"] = gen.get_state()
    if ema is not None:
        tensors.update({f"ema.{i}": e.detach().cpu().contiguous() for i, e in enumerate(ema.shadow)})
    save_file(tensors, str(path / "state.safetensors.tmp"))
    (path / "state.safetensors.tmp").replace(path / "state.safetensors")
    meta = {"epochs": result.epochs, "history": result.history, "minutes": result.minutes,
            "optim_scalars": scalars, "param_groups": osd["param_groups"]}
    (path / "state.json").write_text(json.dumps(meta))


def _load_state(path: Path, module: nn.Module, opt: torch.optim.Optimizer, gen: torch.Generator,
                ema: WeightAverage | None = None) -> StageResult:
    from safetensors.torch import load_file

    meta = json.loads((path / "state.json").read_text())
    tensors = load_file(str(path / "state.safetensors"))
    module.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, strict=True)
    state: dict[int, dict[str, Any]] = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    for pid, sc in meta["optim_scalars"].items():
        for name, val in sc.items():
            state.setdefault(int(pid), {})[name] = torch.tensor(val)
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    gen.set_state(tensors["rng"])
    if ema is not None:
        if f"ema.{len(ema.shadow) - 1}" not in tensors:
            raise ValueError(f"{path}: the saved state has no weight average (trained without ema_power)")
        with torch.no_grad():
            for i, e in enumerate(ema.shadow):
                e.copy_(tensors[f"ema.{i}"])
    return StageResult(history=meta["history"], epochs=meta["epochs"], minutes=meta["minutes"])


def _over_budget(cfg: TrainConfig, start: float) -> bool:
    return cfg.max_minutes is not None and (time.monotonic() - start) / 60.0 >= cfg.max_minutes


def _allreduce_grads(params: list[nn.Parameter]) -> None:
    _, size = world()
    if size == 1:
        return
    for p in params:
        if p.grad is not None:
            torch.distributed.all_reduce(p.grad)
            p.grad /= size


def train_loop(name: str, module: nn.Module, params: Iterable[nn.Parameter], step: StepFn, n_train: int, *,
               cfg: TrainConfig, generator: torch.Generator, val_step: StepFn | None = None, n_val: int = 0,
               state_dir: Path | None = None, resume: bool = False, progress: bool = True,
               after_step: Callable[[int, dict[str, torch.Tensor]], None] | None = None) -> StageResult:
    """Train ``module`` (whose ``params`` the optimiser updates) for ``cfg.epochs`` epochs of ``step``."""
    from tqdm.auto import tqdm

    params = [p for p in params if p.requires_grad]
    if not params:
        raise ValueError(f"stage {name}: nothing to train")
    if n_train == 0:
        raise ValueError(f"stage {name}: no training samples")
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    ema = WeightAverage(params, cfg.ema_power, cfg.ema_max_decay) if cfg.ema_power is not None else None
    result = StageResult()
    if resume and state_dir is not None and (state_dir / "state.json").is_file():
        result = _load_state(state_dir, module, opt, generator, ema)
    rank, size = world()
    batches = max(1, math.ceil(n_train / size / cfg.batch_size))
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(1.0, s / max(1, cfg.epochs * batches)))))
    for _ in range(result.epochs * batches):
        sched.step()
    start = time.monotonic() - 60.0 * result.minutes
    global_step = result.epochs * batches
    log = active_log() if rank == 0 else None  # optional (training.logs); None: nothing else happens
    bar = tqdm(total=cfg.epochs, initial=result.epochs, desc=name, disable=not (progress and rank == 0),
               leave=True, dynamic_ncols=True)
    while result.epochs < cfg.epochs:
        module.train()
        perm = torch.randperm(n_train, generator=generator)[rank::size]
        sums: dict[str, float] = {}
        done = 0
        for b in range(batches):
            idx = perm[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            if idx.numel() == 0:
                continue
            if _over_budget(cfg, start) and size == 1:  # mid-epoch stop (single process: no rank to wait for)
                result.stopped = "time budget"
                break
            done += 1
            out = step(idx)
            opt.zero_grad(set_to_none=True)
            out["loss"].backward()
            _allreduce_grads(params)
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            sched.step()
            global_step += 1
            if ema is not None:
                ema.update(global_step)
            if after_step is not None:
                after_step(global_step, out)
            if log is not None:
                log.on_step(name, global_step, out)
            for k, v in out.items():
                if torch.is_tensor(v) and v.ndim == 0:
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
        for k, v in sums.items():
            result.history.setdefault(k, []).append(v / max(done, 1))
        if val_step is not None and n_val > 0:
            if ema is not None:  # validated as it will be used
                ema.swap()
            module.eval()
            vsums: dict[str, float] = {}
            nb = 0
            with torch.no_grad():
                for s in range(0, n_val, cfg.batch_size):
                    vout = val_step(torch.arange(s, min(n_val, s + cfg.batch_size)))
                    nb += 1
                    for k, v in vout.items():
                        if torch.is_tensor(v) and v.ndim == 0:
                            vsums[k] = vsums.get(k, 0.0) + float(v)
            for k, v in vsums.items():
                result.history.setdefault(f"val_{k}", []).append(v / nb)
            if ema is not None:
                ema.swap()
        result.epochs += 1
        result.minutes = (time.monotonic() - start) / 60.0
        if log is not None:
            log.on_epoch(name, result.epochs, {k: v[-1] for k, v in result.history.items() if v}, global_step)
        bar.update(1)
        bar.set_postfix({k: f"{v[-1]:.4g}" for k, v in result.history.items() if k in ("loss", "val_loss")})
        if state_dir is not None and rank == 0:
            _save_state(state_dir, module, opt, generator, result, ema=ema)
        if result.stopped or (_over_budget(cfg, start) and result.epochs < cfg.epochs):
            result.stopped = "time budget"
            break
    bar.close()
    if ema is not None:  # the stage ends with the average (what its checkpoint keeps)
        ema.swap()
    return result
