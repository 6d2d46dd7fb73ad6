"""Policies for the simulation's calibration checks (``tools/sim_calibration.py``), not for demonstrations.

- :class:`ActionRecorder` wraps a policy and keeps every action it returns (and the expert's phase label).
- :class:`OpenLoopReplay` plays such a recording back tick by tick, blind to what it observes: on another
  seed (other bond strengths, pose jitter) it should mostly fail, or the task would not need feedback.
- :class:`SquarePriorExpert` is the scripted expert that believes every workpiece is the square: it plans
  on the square's edge geometry (only the "lifted" flags are real), so it should do worse on the triangle.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.policies.expert.expert import PHASE_NAMES, ScriptedExpert
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.types import Action, FastObservation, GripperCommand, SlowObservation

__all__ = ["ActionRecorder", "OpenLoopReplay", "SquarePriorExpert"]

GEOMETRY_KEYS = ("edge_point", "normal", "magnet", "s")


class ActionRecorder(Policy):
    """Delegates to ``inner`` and records (action, phase) per control tick."""

    def __init__(self, inner: Policy) -> None:
        self.inner = inner
        self.name = f"recorded_{getattr(inner, 'name', 'policy')}"
        self.phase_names = list(getattr(inner, "phase_names", []) or [])
        self.actions: list[Action] = []
        self.phases: list[int] = []

    @property
    def requirements(self) -> PolicyRequirements:
        return self.inner.requirements

    @property
    def phase(self) -> int:
        return int(getattr(self.inner, "phase", -1))

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)
        self.actions, self.phases = [], []

    def plan(self, slow_obs: SlowObservation) -> Plan:
        return self.inner.plan(slow_obs)

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        action = self.inner.act(plan, fast_obs)
        self.actions.append(Action({k: np.array(v, copy=True) for k, v in action.joint_velocities.items()},
                                   dict(action.gripper)))
        self.phases.append(self.phase)
        return action


class OpenLoopReplay(Policy):
    """Replays recorded actions in order, whatever it observes; holds still (gripper as last commanded) after
    the recording ends. ``phase`` follows the recording, so the metrics score the same phases."""

    name = "open_loop_replay"

    def __init__(self, actions: list[Action], phases: list[int], phase_names: list[str] | None = None) -> None:
        if not actions:
            raise ValueError("open-loop replay needs a recording with at least one action")
        self.actions = actions
        self.phases = phases
        self.phase_names = list(phase_names or PHASE_NAMES)
        self.k = 0

    @property
    def requirements(self) -> PolicyRequirements:
        return PolicyRequirements(cameras=(), needs_context=False, history_steps=1)

    @property
    def phase(self) -> int:
        return self.phases[min(self.k, len(self.phases)) - 1] if self.k else -1

    def reset(self, seed: int | None = None) -> None:
        self.k = 0

    def plan(self, slow_obs: SlowObservation) -> Plan:
        return Plan(slow_obs.stamp, np.array([float(self.k)]), {"skill": -1})

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        if self.k < len(self.actions):
            action = self.actions[self.k]
        else:
            last = self.actions[-1]
            action = Action({k: np.zeros_like(v) for k, v in last.joint_velocities.items()},
                            {k: GripperCommand(g.width, g.max_force) for k, g in last.gripper.items()})
        self.k += 1
        return action


class SquarePriorExpert(ScriptedExpert):
    """The scripted expert with the square's edge geometry in place of the real workpiece's."""

    name = "expert_square_prior"

    def __init__(self, cell: CellConfig, square_context: dict[str, Any], **overrides: Any) -> None:
        flaps = square_context.get("flaps") or []
        if not flaps:
            raise ValueError("the square prior needs a square task context with its flaps")
        self.square = square_context
        super().__init__(cell, **overrides)

    def plan(self, slow_obs: SlowObservation) -> Plan:
        real = dict(slow_obs.context)
        if real.get("flaps"):
            prior = self.square["flaps"]
            flaps = []
            for i, f in enumerate(real["flaps"]):
                g = prior[i % len(prior)]
                flaps.append({**f, **{k: g[k] for k in GEOMETRY_KEYS if k in g}})
            real = {**real, "flaps": flaps, "polygon": self.square["polygon"], "center": self.square["center"]}
        return super().plan(replace(slow_obs, context=real))
