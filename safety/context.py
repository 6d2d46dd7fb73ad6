"""Per-tick kinematic context shared by all limits: each arm's model updated once, tool frames, dt.

The filter calls :meth:`ArmKinematics.update` once per tick per arm (one Pinocchio pass); every limit then
reads the cached tool pose and Jacobian (or asks the updated model for other frames) instead of running its
own kinematics.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.types import Wrench

__all__ = ["ArmKinematics", "TickContext"]


class ArmKinematics:
    """One arm: its model placed at the base pose, its tool frame, its columns in the decision vector."""

    def __init__(self, name: str, model: RobotModel, tool_frame: str, columns: slice) -> None:
        self.name = name
        self.model = model
        self.tool_frame = tool_frame
        self.tool_id = model.frame_id(tool_frame)
        self.columns = columns
        self.dof = model.dof
        self.q = np.zeros(self.dof)
        self.tool_position = np.zeros(3)
        self.tool_jacobian = np.zeros((6, self.dof))
        self._base_R = model.base[:3, :3].copy()
        self._base_p = model.base[:3, 3].copy()
        self._base_is_translation = bool(np.array_equal(self._base_R, np.eye(3)))

    def update(self, q: np.ndarray) -> None:
        """One kinematics pass; then the tool point and its Jacobian in world axes (RobotModel's conventions,
        read from the Pinocchio data directly: the per-call wrappers cost more than the kinematics)."""
        self.q = q
        m = self.model
        m.update(q)
        jac = pin.getFrameJacobian(m.model, m.data, self.tool_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        if self._base_is_translation:
            self.tool_position = m.data.oMf[self.tool_id].translation + self._base_p
            self.tool_jacobian = jac
        else:
            self.tool_position = self._base_R @ m.data.oMf[self.tool_id].translation + self._base_p
            self.tool_jacobian = np.vstack((self._base_R @ jac[:3], self._base_R @ jac[3:]))

    def frame_rotation(self, frame_id: int) -> np.ndarray:
        """World orientation of a model frame at the last update (cheaper than ``RobotModel.frame_pose``)."""
        # Copy inside the expression: the SE3 that ``oMf[i]`` returns can be a temporary, and a view of its
        # rotation kept beyond this statement would read freed memory.
        if self._base_is_translation:
            return self.model.data.oMf[frame_id].rotation.copy()
        return self._base_R @ self.model.data.oMf[frame_id].rotation


@dataclass
class TickContext:
    """Everything a limit may read at one tick. ``qd_prev`` is the previous filtered command, concatenated."""

    stamp: float
    dt: float
    arms: dict[str, ArmKinematics]
    qd_prev: np.ndarray
    wrenches: Mapping[str, Wrench] = field(default_factory=dict)  # newest sample per force sensor (sensor frame)
