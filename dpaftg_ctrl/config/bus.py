"""zenoh bus settings. Defaults: peer mode, multicast scouting off, loopback only."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from dpaftg_ctrl.config.base import StrictModel

__all__ = ["BusConfig", "TlsConfig", "insecure_endpoints"]

SECURE_PROTOCOLS = ("tls", "quic")  # zenoh links that run TLS


def _host(endpoint: str) -> tuple[str, str]:
    """'tcp/127.0.0.1:7447' -> ('tcp', '127.0.0.1'); '[::1]' loses its brackets."""
    proto, _, addr = endpoint.partition("/")
    host = addr.split("#", 1)[0].rsplit(":", 1)[0].strip("[]")
    return proto, host


def _loopback(host: str) -> bool:
    return host in ("localhost", "::1") or host.startswith("127.")


def insecure_endpoints(listen: tuple[str, ...]) -> list[str]:
    """Listening endpoints beyond loopback without TLS."""
    out = []
    for endpoint in listen:
        proto, host = _host(endpoint)
        if proto not in SECURE_PROTOCOLS and not _loopback(host):
            out.append(endpoint)
    return out


class TlsConfig(StrictModel):
    root_ca_certificate: str
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    enable_mtls: bool = False

    @model_validator(mode="after")
    def _files_exist(self) -> TlsConfig:
        missing = [f"{k}: {v}" for k, v in self.model_dump().items()
                   if isinstance(v, str) and not Path(v).is_file()]
        if missing:
            raise ValueError(f"TLS files not found: {', '.join(missing)}")
        return self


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
    allow_insecure: bool = Field(
        False, description="accept listening beyond loopback without TLS (warned about at every start): the one "
                           "switch that weakens the safety envelope (docs/safety.md)")

    @model_validator(mode="after")
    def _secure(self) -> BusConfig:
        insecure = insecure_endpoints(self.listen)
        if insecure and not self.allow_insecure:
            raise ValueError(f"listening beyond loopback without TLS ({', '.join(insecure)}): use tls/ endpoints "
                             "with a tls block, or set allow_insecure: true")
        endpoints = (*self.listen, *self.connect)
        uses_tls = any(_host(e)[0] in SECURE_PROTOCOLS for e in endpoints)
        if self.tls is not None and endpoints and not uses_tls:
            raise ValueError("a tls block with only plain endpoints (tcp/, udp/): it would protect nothing; use "
                             "tls/ endpoints")
        if self.tls is None and uses_tls:
            raise ValueError("tls/ or quic/ endpoints need a tls block (certificates)")
        return self
