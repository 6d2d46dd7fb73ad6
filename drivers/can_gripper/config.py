"""Config of the CAN gripper driver (type ``can_gripper``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel
from dpaftg_ctrl.config.devices import GripperConfig

__all__ = ["CanGripperConfig", "WidthCalibration"]


class WidthCalibration(StrictModel):
    """Linear map between opening width (m) and motor position (turns)."""

    open_position: float = Field(0.0, description="motor position (turns) at max_width")
    closed_position: float = Field(-8.0, description="motor position (turns) at width 0")


class CanGripperConfig(GripperConfig):
    type: Literal["can_gripper"] = "can_gripper"
    interface: str = Field("socketcan", description="python-can interface")
    channel: str = "can0"
    bitrate: int = Field(1_000_000, gt=0)
    node_id: int = Field(0, ge=0, le=63)
    calibration: WidthCalibration = Field(default_factory=WidthCalibration)
    heartbeat_timeout: PositiveFloat = Field(0.25, description="missing heartbeat after this (s)")
    current_limit: PositiveFloat = Field(10.0, description="motor current limit (A)")
    grasp_current: PositiveFloat = Field(3.0, description="|Iq| above which an object is held (A)")
