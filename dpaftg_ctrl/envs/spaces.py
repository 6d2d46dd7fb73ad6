"""The environment's observation and action layouts, read from a cell config (never fixed dimensions).

Observation (a ``Dict``): ``q`` and ``qd`` (every robot's joints, in the cell's robot order), ``wrench``
([fx, fy, fz, tx, ty, tz] of every force sensor, sensor frame), ``gripper_width`` (every gripper), and
``images`` (the chosen cameras, RGB at the camera config's size) when asked for: the fast observation of the
paper plus what the cameras see, i.e. what the real cell senses; no hidden task state.
Action (a ``Box``): the joint-velocity command of every robot (rad/s, bounded by the shield's velocity box:
the model's limits times ``safety.velocity_fraction``) followed by every gripper's target width (m).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.types import Action, FastObservation, GripperCommand

__all__ = ["Q_SLACK", "CellLayout"]

Q_SLACK = 0.05  # rad beyond the model's joint range still inside the space (the monitor stops 0.01 rad inside)


@dataclass(frozen=True)
class CellLayout:
    """Where each device's values sit in the flat vectors of the spaces."""

    robots: tuple[str, ...]
    dofs: tuple[int, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    qd_limit: np.ndarray  # the model's velocity limits (rad/s)
    velocity_fraction: float
    sensors: tuple[str, ...]
    grippers: tuple[str, ...]
    gripper_max: np.ndarray
    cameras: Mapping[str, tuple[int, int]]  # name -> (height, width)

    @classmethod
    def from_config(cls, cfg: CellConfig, cameras: Sequence[str] = ()) -> CellLayout:

        models = [r.robot_model(placed=False) for r in cfg.robots]
        known = {c.name: c for c in cfg.cameras}
        unknown = [c for c in cameras if c not in known]
        if unknown:
            raise ValueError(f"cameras {unknown} are not in cell '{cfg.name}' (cameras: {sorted(known)})")
        return cls(
            robots=tuple(r.name for r in cfg.robots), dofs=tuple(m.dof for m in models),
            q_min=np.concatenate([m.limits.q_min for m in models]),
            q_max=np.concatenate([m.limits.q_max for m in models]),
            qd_limit=np.concatenate([m.limits.qd_max for m in models]),
            velocity_fraction=float(cfg.safety.velocity_fraction),
            sensors=tuple(s.name for s in cfg.force_sensors), grippers=tuple(g.name for g in cfg.grippers),
            gripper_max=np.array([g.max_width for g in cfg.grippers], dtype=np.float64),
            cameras={c: (known[c].height, known[c].width) for c in cameras})

    @property
    def n_joints(self) -> int:
        return int(sum(self.dofs))

    # -- spaces -----------------------------------------------------------------------------------
    def observation_space(self) -> spaces.Dict:
        n = self.n_joints
        parts: dict[str, spaces.Space[Any]] = {
            "q": spaces.Box(self.q_min - Q_SLACK, self.q_max + Q_SLACK, (n,), np.float64),
            # measured rates and loads have no bound the cell config states: the shield bounds the commands
            "qd": spaces.Box(-np.inf, np.inf, (n,), np.float64),
            "wrench": spaces.Box(-np.inf, np.inf, (6 * len(self.sensors),), np.float64),
            "gripper_width": spaces.Box(0.0, self.gripper_max.copy(), (len(self.grippers),), np.float64),
        }
        if self.cameras:
            parts["images"] = spaces.Dict({name: spaces.Box(0, 255, (h, w, 3), np.uint8)
                                           for name, (h, w) in self.cameras.items()})
        return spaces.Dict(parts)

    def action_space(self) -> spaces.Box:
        v = self.qd_limit * self.velocity_fraction
        low = np.concatenate([-v, np.zeros(len(self.grippers))])
        high = np.concatenate([v, self.gripper_max])
        return spaces.Box(low, high, (self.n_joints + len(self.grippers),), np.float64)

    # -- conversions ------------------------------------------------------------------------------
    def observation(self, obs: FastObservation, images: Mapping[str, np.ndarray] | None = None) -> dict[str, Any]:
        """A fresh observation dict (new arrays every call: callers keep them)."""
        out: dict[str, Any] = {
            "q": np.concatenate([obs.joints[r].q for r in self.robots]).astype(np.float64),
            "qd": np.concatenate([obs.joints[r].qd for r in self.robots]).astype(np.float64),
            "wrench": (np.concatenate([obs.wrenches[s].as_vector() for s in self.sensors]).astype(np.float64)
                       if self.sensors else np.zeros(0)),
            # a finger pair a hair past its opening is still "wide open"; below 0 it is closed
            "gripper_width": np.clip(np.array([obs.grippers[g].width for g in self.grippers], dtype=np.float64),
                                     0.0, self.gripper_max),
        }
        if self.cameras:
            out["images"] = {name: np.array(images[name], dtype=np.uint8) for name in self.cameras} if images \
                else {name: np.zeros((h, w, 3), np.uint8) for name, (h, w) in self.cameras.items()}
        return out

    def action(self, vec: Any) -> Action:
        """An Action from a flat vector: the joint velocities as given (the shield bounds them), each gripper
        width clipped to [0, its opening] (a target, not a safety quantity). Raises ValueError on a wrong
        shape or a non-finite value (the control tick turns that into a POLICY_ERROR stop)."""
        vec = np.asarray(vec, dtype=np.float64)
        want = (self.n_joints + len(self.grippers),)
        if vec.shape != want:
            raise ValueError(f"action: expected shape {want}, got {vec.shape}")
        n = self.n_joints
        grip = np.clip(vec[n:], 0.0, self.gripper_max)  # NaN stays NaN: refused like any policy's
        return Action.from_vector(vec[:n], list(self.robots), list(self.dofs),
                                  {g: GripperCommand(float(w)) for g, w in zip(self.grippers, grip, strict=True)})
