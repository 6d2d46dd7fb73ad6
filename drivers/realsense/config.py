"""Config of the RealSense camera driver (type ``realsense``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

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
