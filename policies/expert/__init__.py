"""The scripted expert (demonstrations, and the reference time of the speed metric)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.policies.expert.expert import PHASE_NAMES, ScriptedExpert
from dpaftg_ctrl.policies.expert.strategy import Strategy, sample_strategy

__all__ = ["PHASE_NAMES", "ScriptedExpert", "Strategy", "make_expert", "sample_strategy"]


def make_expert(cell: CellConfig, checkpoint: Path | None = None, **options: Any) -> ScriptedExpert:
    """The registry's factory. ``options`` override strategy fields (e.g. ``force_reaction=False``)."""
    if checkpoint is not None:
        raise ValueError("the scripted expert has no checkpoint")
    return ScriptedExpert(cell, **options)
