"""Config of the RealSense camera driver (type ``realsense``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from dpaftg_ctrl.config.base import PositiveFloat
from dpaftg_ctrl.config.devices import CameraConfig

__all__ = ["RealsenseConfig"]


class RealsenseConfig(CameraConfig):
    type: Literal["realsense"] = "realsense"
    serial: str = Field(pattern=r"^[0-9A-Za-z_]+$", description="device serial number")
    product: Literal["D415", "D405", "D435", "D455"] = "D415"
    sync_mode: Literal["default", "master", "slave"] = Field("default", description="hardware sync (D415)")
    frame_timeout: PositiveFloat = Field(1.0, description="no frame for this long -> reconnect (s)")
    playback_file: str | None = Field(None, description="play a recording instead of a device")
    playback_repeat: bool = Field(True, description="loop the recording")
    global_time: bool = Field(True, description="device time stamps in the host's time domain (global time)")
    reconnect_backoff_max: PositiveFloat = Field(5.0, description="longest wait between reconnection tries (s)")

    @model_validator(mode="after")
    def _sync_needs_a_sync_connector(self) -> RealsenseConfig:
        if self.sync_mode != "default" and self.product == "D405":
            raise ValueError("the D405 has no hardware sync connector: sync_mode must be 'default'")
        return self
