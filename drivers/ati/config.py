"""Config of the ATI Axia / Net F/T driver (type ``ati_netft``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from dpaftg_ctrl.config.base import PositiveFloat
from dpaftg_ctrl.config.devices import ForceSensorConfig

__all__ = ["AtiNetFtConfig"]


class AtiNetFtConfig(ForceSensorConfig):
    type: Literal["ati_netft"] = "ati_netft"
    host: str = Field(description="sensor IP address")
    port: int = Field(49152, ge=1, le=65535)
    calibration_xml: str | None = Field(None, description="device calibration file (netftapi2.xml)")
    counts_per_force: PositiveFloat | None = Field(None, description="override of the calibration")
    counts_per_torque: PositiveFloat | None = Field(None, description="override of the calibration")
    stale_after: PositiveFloat = Field(0.01, description="no sample for this long marks the stream stale (s)")
