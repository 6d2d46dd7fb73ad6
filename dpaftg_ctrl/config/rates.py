"""Loop rates of the cell."""

from __future__ import annotations

from pydantic import Field, ValidationInfo, field_validator

from dpaftg_ctrl.config.base import StrictModel

__all__ = ["RatesConfig", "integer_ratio"]


def integer_ratio(fast: float, slow: float) -> int | None:
    ratio = fast / slow
    n = round(ratio)
    return n if n >= 1 and abs(ratio - n) < 1e-9 * max(1.0, ratio) else None


class RatesConfig(StrictModel):
    control_hz: float = Field(60.0, ge=10.0, le=1000.0, description="control loop (Hz); at most the robots' "
                                                                     "command link")
    planner_hz: float = Field(5.0, ge=0.1, le=100.0, description="planner (Hz); divides control_hz")

    @field_validator("planner_hz")
    @classmethod
    def _divides(cls, planner_hz: float, info: ValidationInfo) -> float:
        control_hz = info.data.get("control_hz")
        if control_hz is not None and integer_ratio(control_hz, planner_hz) is None:
            raise ValueError(f"planner_hz ({planner_hz:g}) must divide control_hz ({control_hz:g}) into a whole "
                             "number of control ticks")
        return planner_hz

    @property
    def ticks_per_plan(self) -> int:
        n = integer_ratio(self.control_hz, self.planner_hz)
        assert n is not None
        return n
