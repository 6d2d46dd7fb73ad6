"""The environment's reward, built from the paper's evaluation metrics (``dpaftg_ctrl.metrics``).

Per control tick of dt seconds:

- speed (Execution Speed = T_expert / T_trial): ``-time * dt``, so a faster separation scores higher;
- peak force (||F||max and the quality thresholds): ``-force * dt * max(0, |F| - 30 N) / (40 N - 30 N)``, the
  chisel force above the quality-3 threshold, one unit at the unsafe threshold;
- quality events (a gouge or a slip lowers Execution Quality): ``-event`` per gouge, tool slip or gripper slip;
- progress (towards Episode Completion): ``+release * released / bonds``, the share of the magnet bonds let go
  this tick (shaping: 0 gives the metrics' own sparse score);

and once, when the episode terminates:

- separated (Episode Completion): ``+complete + quality * quality_score / 3``, with the episode's Execution
  Quality 0-3 as ``metrics.execution_quality`` scores the trace so far (peak force, slips, gouges);
- aborted (a safety stop: quality 0, the paper's failure): ``-abort``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import Field

from dpaftg_ctrl.config.base import StrictModel
from dpaftg_ctrl.metrics import QualityThresholds

__all__ = ["QUALITY_EVENTS", "RewardWeights", "terminal_reward", "tick_reward"]

QUALITY_EVENTS = ("gouge", "tool_slip", "gripper_slip")


class RewardWeights(StrictModel):
    """The reward's terms (module docstring); ``gymnasium.make(..., reward={...})`` sets any of them."""

    time: float = Field(1.0, ge=0, description="per simulated second")
    force: float = Field(1.0, ge=0, description="per second at the unsafe force threshold")
    event: float = Field(1.0, ge=0, description="per gouge or slip")
    release: float = Field(1.0, ge=0, description="for releasing every bond (shaping)")
    complete: float = Field(10.0, ge=0, description="on separation")
    quality: float = Field(10.0, ge=0, description="on separation at Execution Quality 3")
    abort: float = Field(10.0, ge=0, description="on a safety stop")


def tick_reward(w: RewardWeights, dt: float, *, force_norm: float, released: int, bonds: int,
                task_events: Sequence[Mapping[str, Any]], th: QualityThresholds | None = None) -> float:
    """The per-tick part of the reward (the terminal part is added by the environment)."""
    th = th or QualityThresholds()
    over = max(0.0, force_norm - th.excellent_force) / max(th.unsafe_force - th.excellent_force, 1e-9)
    events = sum(1 for e in task_events if e.get("kind") in QUALITY_EVENTS)
    progress = released / bonds if bonds > 0 else 0.0
    return -w.time * dt - w.force * dt * over - w.event * events + w.release * progress


def terminal_reward(w: RewardWeights, *, separated: bool, aborted: bool, quality: int) -> float:
    """The reward added once when an episode terminates (``quality``: its Execution Quality 0-3)."""
    if aborted:
        return -w.abort
    if separated:
        return w.complete + w.quality * quality / 3.0
    return 0.0
