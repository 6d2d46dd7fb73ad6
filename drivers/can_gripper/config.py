"""Config of the CAN gripper driver (type ``can_gripper``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel
from dpaftg_ctrl.config.devices import GripperConfig

__all__ = ["CanGripperConfig", "WidthCalibration"]


class WidthCalibration(StrictModel):
    """Linear map between opening width (m) and motor position (turns)."""

    open_position: float = Field(0.0, description="motor position (turns) at max_width")
    closed_position: float = Field(-8.0, description="motor position (turns) at width 0")

    @model_validator(mode="after")
    def _distinct(self) -> WidthCalibration:
        if self.open_position == self.closed_position:
            raise ValueError("open_position and closed_position must differ")
        return self


class CanGripperConfig(GripperConfig):
    type: Literal["can_gripper"] = "can_gripper"
    interface: str = Field("socketcan", description="python-can interface")
    channel: str = "can0"
    bitrate: int = Field(1_000_000, gt=0)
    node_id: int = Field(0, ge=0, le=63)
    calibration: WidthCalibration = Field(default_factory=WidthCalibration)
    heartbeat_timeout: PositiveFloat = Field(0.25, description="missing heartbeat after this (s)")
    encoder_rate_hz: PositiveFloat = Field(
        100.0, description="rate of the node's cyclic encoder estimates, one GripperState each (set on the "
                           "ODrive: axis0.config.can.encoder_msg_rate_ms = 1000 / this)")
    current_limit: PositiveFloat = Field(10.0, description="motor current limit (A)")
    grasp_current: PositiveFloat = Field(3.0, description="|Iq| above which an object is held (A)")
    force_per_amp: PositiveFloat = Field(8.0, description="jaw force per ampere of Iq (N/A), from a force gauge")
    velocity_limit: PositiveFloat = Field(20.0, description="motor velocity limit (turns/s)")
    input_mode: Literal["trap_traj", "pos_filter", "passthrough"] = Field(
        "pos_filter", description="ODrive input mode for position commands")
    grasp_position_error: PositiveFloat = Field(
        0.003, description="jaws stalled this far (m) wider than commanded while closing = holding an object")
    stall_speed: PositiveFloat = Field(0.002, description="jaw speed (m/s) below which the jaws count as stalled")
    connect_timeout: PositiveFloat = Field(1.0, description="connect() fails without closed loop by then (s)")
    idle_on_close: bool = Field(False, description="close() puts the axis in IDLE (drops a held part!)")
