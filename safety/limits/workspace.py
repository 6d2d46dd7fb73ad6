"""Soft Cartesian box for a tool point, in barrier form: ``rate (lo - p) <= J_p qd <= rate (hi - p)``."""

from __future__ import annotations

import numpy as np

from dpaftg_ctrl.safety.context import TickContext
from dpaftg_ctrl.safety.limits.base import Limit, barrier_rate
from dpaftg_ctrl.safety.rows import Rows

__all__ = ["WorkspaceBox"]


class WorkspaceBox(Limit):
    """Keeps ``robot``'s tool point inside an axis-aligned world box; three soft rows (x, y, z)."""

    soft = True

    def __init__(self, robot: str, columns: slice, lower: np.ndarray, upper: np.ndarray, rate: float) -> None:
        self.name = f"workspace[{robot}]"
        self.robot = robot
        self.columns = columns
        self.count = 3
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        self.rate = float(rate)
        self._dt, self._gain = 0.0, 0.0

    def rows(self, ctx: TickContext) -> Rows:
        arm = ctx.arms[self.robot]
        if ctx.dt != self._dt:
            self._dt, self._gain = ctx.dt, barrier_rate(self.rate, ctx.dt)
        gain = self._gain
        p = arm.tool_position
        return Rows(self.name, self.columns, gain * (self.lower - p), gain * (self.upper - p), soft=True,
                    A=arm.tool_jacobian[:3])
