"""zenoh bus settings. Defaults: peer mode, multicast scouting off, loopback only."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from dpaftg_ctrl.config.base import StrictModel

__all__ = ["BusConfig", "TlsConfig"]


class TlsConfig(StrictModel):
    root_ca_certificate: str
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    enable_mtls: bool = False


class BusConfig(StrictModel):
    enabled: bool = True
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = Field(("tcp/127.0.0.1:0",), description="zenoh endpoints to listen on")
    connect: tuple[str, ...] = Field((), description="zenoh endpoints to connect to")
    multicast_scouting: bool = False
    key_prefix: str = Field("dpaftg", pattern=r"^[A-Za-z0-9_\-/]+$")
    tls: TlsConfig | None = None
    access_control: dict[str, object] | None = Field(None, description="zenoh access_control block")
    io_process: bool = Field(
        True, description="control node: its zenoh session lives in a bridge process, so that zenoh's threads "
                          "never wait for (or take) the control loop's GIL (dpaftg_ctrl/bus/bridge.py)")
