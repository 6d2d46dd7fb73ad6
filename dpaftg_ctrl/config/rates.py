"""Loop rates of the cell."""

from __future__ import annotations

from pydantic import ValidationInfo, field_validator

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel

__all__ = ["RatesConfig", "integer_ratio"]


def integer_ratio(fast: float, slow: float) -> int | None:
    ratio = fast / slow
    n = round(ratio)
    return n if n >= 1 and abs(ratio - n) < 1e-9 * max(1.0, ratio) else None


class RatesConfig(StrictModel):
    control_hz: PositiveFloat = 60.0
    planner_hz: PositiveFloat = 5.0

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
