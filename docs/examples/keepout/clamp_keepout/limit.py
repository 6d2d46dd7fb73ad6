"""A keep-out box around a fixture: the tool point of one robot stays ``clearance`` outside an axis-aligned box.

One soft barrier row on the separation ``h`` of the tool point from the box along its most separating axis
(``h >= 0`` outside; the Euclidean distance is at least ``h``): ``n . J_p qd >= -g (h - clearance)``, with ``n``
that axis's outward normal and ``g`` the exact discretisation of the rate, as the workspace rows have it.
Motion away from the box is never limited; further than ``activation`` from it the row is off.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from dpaftg_ctrl.safety.context import ArmKinematics, TickContext
from dpaftg_ctrl.safety.limits import UserLimit, barrier_rate
from dpaftg_ctrl.safety.rows import INACTIVE, Rows
from dpaftg_ctrl.safety.testing import ToolApproach


class KeepOutParams(BaseModel):
    """The keys of one ``keep_out_box`` entry in the cell file's ``safety.limits``."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    robot: str
    min: tuple[float, float, float]
    max: tuple[float, float, float]
    clearance: float = Field(0.02, ge=0.0, le=0.2, description="kept outside the box (m)")
    rate: float = Field(10.0, gt=0.0, le=100.0, description="barrier rate (1/s)")
    activation: float = Field(0.3, gt=0.0, le=2.0, description="no row further than this from the box (m)")

    @model_validator(mode="after")
    def _ordered(self) -> KeepOutParams:
        if any(lo >= hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"min {self.min} must be below max {self.max} on every axis")
        return self


class KeepOutBox(UserLimit):
    Params = KeepOutParams
    soft = True

    def __init__(self, params: KeepOutParams, columns: slice) -> None:
        self.name = f"keep_out[{params.robot}]"
        self.robot = params.robot
        self.columns = columns
        self.count = 1
        self.lower, self.upper = np.array(params.min), np.array(params.max)
        self.clearance, self.rate, self.activation = params.clearance, params.rate, params.activation
        self._off = Rows(self.name, columns, np.array([-INACTIVE]), np.array([INACTIVE]), soft=True,
                         A=np.zeros((1, columns.stop - columns.start)))

    @classmethod
    def build(cls, params: KeepOutParams, arms: Mapping[str, ArmKinematics], safety: Any) -> KeepOutBox:
        return cls(params, arms[params.robot].columns)

    def separation(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """``h`` along the most separating axis and that axis's outward normal."""
        gaps = np.concatenate((self.lower - p, p - self.upper))  # -x, -y, -z, +x, +y, +z faces
        face = int(np.argmax(gaps))
        normal = np.zeros(3)
        normal[face % 3] = -1.0 if face < 3 else 1.0
        return float(gaps[face]), normal

    def rows(self, ctx: TickContext) -> Rows:
        arm = ctx.arms[self.robot]
        h, normal = self.separation(arm.tool_position)
        if h - self.clearance > self.activation:
            return self._off
        gain = barrier_rate(self.rate, ctx.dt)
        return Rows(self.name, self.columns, np.array([-gain * (h - self.clearance)]), np.array([INACTIVE]),
                    soft=True, A=(normal @ arm.tool_jacobian[:3])[None, :])

    def distance(self, p: np.ndarray) -> float:
        """The property's own measure: Euclidean distance from the box, less the clearance (m)."""
        outside = np.maximum(np.maximum(self.lower - p, p - self.upper), 0.0)
        inside = min(float(np.min(p - self.lower)), float(np.min(self.upper - p)))
        return (float(np.linalg.norm(outside)) if outside.any() else -inside) - self.clearance

    def properties(self, kit: Any) -> Sequence[ToolApproach]:
        """Driving the tool at the box, from anywhere it may start, never brings it inside the clearance."""
        return [ToolApproach(f"{self.name}:approach", self.name, self.robot, self.distance,
                             0.5 * (self.lower + self.upper), tolerance=2e-3,
                             summary=f"driving {self.robot}'s tool at the keep-out box never brings it closer "
                                     f"than the clearance ({self.clearance} m) less 2 mm")]
