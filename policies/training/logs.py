"""Optional training logs: hooks the trainer loop calls when a log is active (none by default, so a run without
one trains and writes exactly what it did before).

``run_training(..., log=TensorBoardLog(out / "tensorboard"))`` (``dpaftg train --log tensorboard``) writes
TensorBoard event files beside the JSON history: per optimiser step the stage's scalar outputs
(``<stage>/train/<key>``) and, for the VQ-VAE, the batch's codebook use (``<stage>/codebook/batch_*``); per
epoch the means of ``history.json`` (``<stage>/epoch/<key>``, validation as ``<stage>/val/<key>``); after a stage
its figures (``<stage>/codebook/used_fraction``, ``.../perplexity`` over the whole training set, ``.../val_*``
over the validation set).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping
from contextvars import ContextVar
from pathlib import Path
from typing import Any, Protocol

import torch

__all__ = ["TensorBoardLog", "TrainingLog", "active_log", "training_log"]


class TrainingLog(Protocol):
    def on_step(self, stage: str, step: int, out: Mapping[str, Any]) -> None: ...

    def on_epoch(self, stage: str, epoch: int, means: Mapping[str, float], step: int) -> None: ...

    def on_stage(self, stage: str, info: Mapping[str, Any], epoch: int) -> None: ...

    def close(self) -> None: ...


_ACTIVE: ContextVar[TrainingLog | None] = ContextVar("dpaftg_training_log", default=None)


def active_log() -> TrainingLog | None:
    """The log of the training run in progress (None: no logging)."""
    return _ACTIVE.get()


@contextlib.contextmanager
def training_log(log: TrainingLog | None) -> Iterator[TrainingLog | None]:
    """Make ``log`` the active log inside the block (None: no logging)."""
    token = _ACTIVE.set(log)
    try:
        yield log
    finally:
        _ACTIVE.reset(token)


def batch_codebook(indices: torch.Tensor) -> tuple[int, float]:
    """Distinct codes in a batch of code indices and the perplexity exp(H) of their frequencies."""
    counts = torch.bincount(indices.detach().reshape(-1).long().cpu()).double()
    p = counts[counts > 0] / counts.sum()
    return int(p.numel()), float(math.exp(float(-(p * p.log()).sum())))


class TensorBoardLog:
    """TensorBoard event files in ``log_dir`` (torch.utils.tensorboard; the ``tensorboard`` extra)."""

    def __init__(self, log_dir: str | Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:
            raise ImportError(f"--log tensorboard needs the tensorboard package ({exc}): "
                              "pip install -e '.[tensorboard]'") from None
        self.log_dir = Path(log_dir)
        self.writer = SummaryWriter(log_dir=str(self.log_dir))

    def on_step(self, stage: str, step: int, out: Mapping[str, Any]) -> None:
        for key, value in out.items():
            if torch.is_tensor(value) and value.ndim == 0:
                self.writer.add_scalar(f"{stage}/train/{key}", float(value.detach()), step)
        indices = out.get("indices")
        if torch.is_tensor(indices) and indices.numel() > 0:
            used, perplexity = batch_codebook(indices)
            self.writer.add_scalar(f"{stage}/codebook/batch_used", used, step)
            self.writer.add_scalar(f"{stage}/codebook/batch_perplexity", perplexity, step)

    def on_epoch(self, stage: str, epoch: int, means: Mapping[str, float], step: int) -> None:
        for key, value in means.items():
            tag = f"{stage}/val/{key[4:]}" if key.startswith("val_") else f"{stage}/epoch/{key}"
            self.writer.add_scalar(tag, value, epoch)

    def on_stage(self, stage: str, info: Mapping[str, Any], epoch: int) -> None:
        step = epoch
        for name, suffix in (("codebook_usage", ""), ("codebook_usage_val", "val_")):
            usage = info.get(name)
            if isinstance(usage, Mapping):
                for key in ("used", "used_fraction", "perplexity"):
                    if key in usage:
                        self.writer.add_scalar(f"{stage}/codebook/{suffix}{key}", float(usage[key]), step)
                if usage.get("counts"):
                    self.writer.add_histogram(f"{stage}/codebook/{suffix}counts",
                                              torch.repeat_interleave(torch.arange(len(usage["counts"])),
                                                                      torch.tensor(usage["counts"])), step)
        for key in ("epochs", "minutes"):
            if isinstance(info.get(key), int | float):
                self.writer.add_scalar(f"{stage}/{key}", float(info[key]), step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
