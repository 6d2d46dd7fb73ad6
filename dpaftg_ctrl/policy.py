"""The two-rate policy protocol (docs/architecture.md, "The control tick"): every method, baseline, ablation
and the scripted expert.

- ``plan(slow_obs) -> Plan`` at the planner rate. DPA-FTG: a snapped codebook latent z_k; Diffusion Policy:
  an action chunk; RDP: a latent chunk; BC: nothing (``Plan.empty``).
- ``act(plan, fast_obs) -> Action`` at the control rate. It may keep state (a GRU hidden state, a chunk
  cursor); ``reset()`` clears it at the start of an episode. A policy whose fast loop runs slower than the
  control rate (RDP at 20 Hz) sets ``act_hz``; the scheduler then calls ``act`` at that rate and holds the
  action between calls.

The scheduler never special-cases a method: whatever a policy needs from the cell is declared in
``PolicyRequirements``.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from dpaftg_ctrl.types import Action, FastObservation, SlowObservation

__all__ = ["Plan", "Policy", "PolicyRequirements"]


@dataclass(frozen=True)
class Plan:
    """A planner output. ``stamp`` is the time of the observation it was computed from.

    ``payload`` is method-specific (a latent vector, an action chunk, a phase label, ...); ``info`` carries
    what telemetry should show (the skill index, the denoising steps used, ...).
    """

    stamp: float
    payload: Any = None
    info: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def empty(cls, stamp: float) -> Plan:
        return cls(stamp, None, {})


@dataclass(frozen=True)
class PolicyRequirements:
    """What a policy needs from the cell, so that the scheduler builds exactly those observations.

    ``history_steps`` is T_h, counted in control ticks, sampled every ``history_stride`` ticks.
    ``cameras`` empty means the slow observation carries no images (nothing is rendered or decoded).
    """

    cameras: tuple[str, ...] = ()
    image_size: tuple[int, int] | None = None  # (height, width) after resizing; None = native
    image_history: int = 1
    history_steps: int = 12
    history_stride: int = 1
    act_hz: float | None = None  # None: every control tick
    needs_context: bool = False  # the workpiece geometry (the scripted expert only)


class Policy(abc.ABC):
    """Base class of every policy. Subclasses implement ``plan`` and ``act``."""

    name: str = "policy"

    @property
    def requirements(self) -> PolicyRequirements:
        return PolicyRequirements()

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 - optional hook
        """Clear the per-episode state (hidden state, chunk cursor, RNG) before an episode."""

    @abc.abstractmethod
    def plan(self, slow_obs: SlowObservation) -> Plan: ...

    @abc.abstractmethod
    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        """``plan`` is the newest plan visible at this tick (zero-order hold), None before the first."""
