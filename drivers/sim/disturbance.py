"""The simulated arms' command disturbances (DART, Laskey et al. 2017): offsets added, as their rates, to the
velocity an arm tracks while the expert demonstrates. The expert sees where the arm went and answers it; the
recorded actions stay the expert's own.

Two offsets, each an Ornstein-Uhlenbeck process with a stream of its own per (episode, arm):

- :class:`JointOffset`: per joint, anywhere (the drifts a learned policy makes in free space);
- :class:`PressOffset`: the chisel pushed toward the substrate (or lifted off it) while its tip is near it, a
  scalar process along world z, orientation held. It is the learned policy's failure in contact (docs/learning.md,
  eighth round): a press on the stiff substrate that the undisturbed demonstrations never show, so nothing
  taught pi_motion the force that follows and the answer to it.
"""

from __future__ import annotations

import numpy as np

from dpaftg_ctrl.config.simulation import DisturbanceConfig
from dpaftg_ctrl.robot_model import RobotModel

__all__ = ["JointOffset", "PressOffset"]


class JointOffset:
    """Per-joint offset (rad); :meth:`step` returns its change over one command period."""

    def __init__(self, cfg: DisturbanceConfig, dof: int, dt: float, rng: np.random.Generator) -> None:
        self.std = cfg.joint_offset_std
        self.a = float(np.exp(-dt / cfg.correlation_s))
        self.rng = rng
        self.x = np.zeros(dof)

    def step(self) -> np.ndarray:
        before = self.x
        self.x = self.a * before + np.sqrt(1.0 - self.a * self.a) * self.std * self.rng.standard_normal(len(before))
        return self.x - before


class PressOffset:
    """Depth (m) the tool is pushed toward the substrate; :meth:`step` returns the joint change that moves the
    tool frame by the depth's change along world -z, its orientation held (damped least squares)."""

    DAMPING = 1e-4

    def __init__(self, cfg: DisturbanceConfig, model: RobotModel, tool_frame: str, dt: float,
                 rng: np.random.Generator) -> None:
        self.std = cfg.press_std
        self.near = cfg.press_near_m
        self.a = float(np.exp(-dt / cfg.correlation_s))
        self.rng = rng
        self.model = model
        self.frame = model.frame_id(tool_frame)
        self.both_ways = cfg.press_direction == "both"
        self.x = 0.0  # the process

    @property
    def depth(self) -> float:
        """Toward the substrate (m); negative: lifted."""
        return self.x if self.both_ways else abs(self.x)

    def step(self, q: np.ndarray, tip_height: float) -> np.ndarray:
        """``tip_height``: the chisel tip above the substrate surface (m). Near it the process moves; elsewhere
        it relaxes toward zero with its own correlation time (no jump when the tool lifts off)."""
        before = self.depth
        self.x *= self.a
        if tip_height < self.near:
            self.x += np.sqrt(1.0 - self.a * self.a) * self.std * float(self.rng.standard_normal())
        change = self.depth - before
        if change == 0.0:
            return np.zeros(self.model.dof)
        self.model.update(q)
        jac = self.model.frame_jacobian(self.frame)
        twist = np.array([0.0, 0.0, -change, 0.0, 0.0, 0.0])
        return jac.T @ np.linalg.solve(jac @ jac.T + self.DAMPING * np.eye(6), twist)
