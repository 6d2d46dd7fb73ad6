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
    port: int = Field(49152, ge=1, le=65535, description="the sensor's RDT port")
    bind_host: str = Field("0.0.0.0", description="local address to receive RDT records on")
    calibration_xml: str | None = Field(
        None, description="netftapi2.xml: a saved file or an http URL; default http://<host>/netftapi2.xml")
    counts_per_force: PositiveFloat | None = Field(None, description="override of the calibration (counts per N)")
    counts_per_torque: PositiveFloat | None = Field(None, description="override (counts per N m)")
    stale_after: PositiveFloat = Field(0.01, description="no sample for this long marks the stream stale (s)")
    bias: Literal["software", "device"] = Field(
        "software", description="tare(): subtract in the driver, or send the RDT set-bias command to the sensor")
    restart_after: PositiveFloat = Field(0.5, description="no record for this long -> send the start request again")
    max_sequence_gap: int = Field(1000, gt=0, description="a larger rdt_sequence jump is a stray datagram")
    connect_timeout: PositiveFloat = Field(1.0, description="connect() fails without a first record by then (s)")
