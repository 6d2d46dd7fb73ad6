"""Contact-force barrier on the tool point: ``n . J_p qd <= k (F_max - |F|)`` with n the push direction.

``Wrench.force`` is the force the environment exerts on the tool, in the sensor frame. The tool pushes into
the environment along ``n = -F / |F|`` (world axes). As the low-passed ``|F|`` approaches ``F_max`` the speed
allowed along n shrinks to zero and turns into a required retreat above it; motion away from the contact is
never limited. Below ``activation`` newtons the row is off (the direction of a tiny force is noise).
"""

from __future__ import annotations

import math

import numpy as np

from dpaftg_ctrl.safety.context import TickContext
from dpaftg_ctrl.safety.limits.base import Limit
from dpaftg_ctrl.safety.rows import INACTIVE, Rows

__all__ = ["ContactForceBarrier", "LowPassForce"]


class LowPassForce:
    """First-order low-pass of a 3-vector sampled at irregular times (cut-off in Hz)."""

    def __init__(self, cutoff_hz: float) -> None:
        self.cutoff_hz = float(cutoff_hz)
        self.value: np.ndarray | None = None
        self.stamp: float | None = None

    def reset(self) -> None:
        self.value = None
        self.stamp = None

    def update(self, stamp: float, sample: np.ndarray) -> np.ndarray:
        if self.value is None or self.stamp is None:
            self.value = np.array(sample, dtype=np.float64)
        elif stamp > self.stamp:
            alpha = -math.expm1(-2.0 * math.pi * self.cutoff_hz * (stamp - self.stamp))
            self.value = self.value + alpha * (sample - self.value)
        else:  # the same sample again (or an older one): nothing new to filter
            return self.value
        self.stamp = stamp
        return self.value


class ContactForceBarrier(Limit):
    """One soft row over the columns of the robot that carries the force sensor."""

    soft = True

    def __init__(self, sensor: str, robot: str, columns: slice, *, sensor_frame_id: int, force_limit: float,
                 gain: float, activation: float, cutoff_hz: float) -> None:
        self.name = f"contact_force[{sensor}]"
        self.sensor = sensor
        self.robot = robot
        self.columns = columns
        self.count = 1
        self.sensor_frame_id = sensor_frame_id
        self.force_limit = float(force_limit)
        self.gain = float(gain)
        self.activation = float(activation)
        self.filter = LowPassForce(cutoff_hz)
        self.force_world = np.zeros(3)  # last filtered force in world axes (for logs and tests)
        self._direction = np.zeros(3)
        self._off_rows = Rows(self.name, columns, np.array([-INACTIVE]), np.array([INACTIVE]), soft=True,
                              A=np.zeros((1, columns.stop - columns.start)))

    def reset(self) -> None:
        self.filter.reset()
        self.force_world = np.zeros(3)

    @property
    def force_norm(self) -> float:
        f = self.force_world
        return math.sqrt(f @ f)

    def rows(self, ctx: TickContext) -> Rows:
        arm = ctx.arms[self.robot]
        wrench = ctx.wrenches.get(self.sensor)
        if wrench is not None:
            filtered = self.filter.update(wrench.stamp, wrench.force)
            rotation = arm.frame_rotation(self.sensor_frame_id)
            self.force_world = rotation @ filtered
        elif self.filter.value is not None:  # no new sample: hold the last one, turned with the sensor
            rotation = arm.frame_rotation(self.sensor_frame_id)
            self.force_world = rotation @ self.filter.value
        norm = self.force_norm
        if norm < self.activation or norm == 0.0:
            return self._off_rows
        push = -self.force_world / norm
        a = (push @ arm.tool_jacobian[:3])[None, :]
        return Rows(self.name, self.columns, np.array([-INACTIVE]),
                    np.array([self.gain * (self.force_limit - norm)]), soft=True, A=a)

    @property
    def count_columns(self) -> int:
        return self.columns.stop - self.columns.start
