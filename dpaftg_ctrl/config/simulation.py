"""Settings of the simulated world (only for cells whose devices are of type ``pybullet``)."""

from __future__ import annotations

from pydantic import Field

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel

__all__ = ["SimulationConfig"]


class SimulationConfig(StrictModel):
    physics_hz: PositiveFloat = Field(1000.0, description="physics step rate; a multiple of control_hz")
    gui: bool = False
    seed: int = 0
    workpiece: str = Field("square", description="a built-in shape name or a workpiece YAML file")
