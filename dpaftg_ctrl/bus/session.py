"""Opening a zenoh session from the cell's bus config (peer mode, multicast scouting off, loopback by default).

Endpoints, TLS/mTLS and access control come from YAML (``bus:``); nothing else is read from the environment.
"""

from __future__ import annotations

import json
import logging
import socket
import time
from typing import Any

from dpaftg_ctrl.config.bus import BusConfig, insecure_endpoints

__all__ = ["free_tcp_endpoint", "next_sequence_base", "open_session", "zenoh_config"]


def zenoh_config(bus: BusConfig, *, listen: tuple[str, ...] | None = None,
                 connect: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The zenoh JSON5 config (as a dict) for ``bus``; ``listen``/``connect`` override the file's endpoints."""
    cfg: dict[str, Any] = {
        "mode": bus.mode,
        "listen": {"endpoints": list(bus.listen if listen is None else listen)},
        "connect": {"endpoints": list(bus.connect if connect is None else connect)},
        "scouting": {"multicast": {"enabled": bool(bus.multicast_scouting)}},
    }
    if bus.tls is not None:
        tls = {k: v for k, v in bus.tls.model_dump().items() if v is not None}
        cfg["transport"] = {"link": {"tls": tls}}
    if bus.access_control is not None:
        cfg["access_control"] = dict(bus.access_control)
    return cfg


def open_session(bus: BusConfig, **overrides: Any) -> Any:
    """Open a zenoh session for ``bus`` (imports zenoh here: the CLI stays light)."""
    import zenoh

    insecure = insecure_endpoints(overrides.get("listen") or bus.listen)
    if insecure:  # only reachable with allow_insecure: true (the config refuses it otherwise)
        logging.getLogger(__name__).warning("bus listens beyond loopback without TLS on %s (allow_insecure: "
                                            "true)", ", ".join(insecure))
    return zenoh.open(zenoh.Config.from_json5(json.dumps(zenoh_config(bus, **overrides))))


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<port>`` with a port that was free a moment ago (tests, benchmarks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def next_sequence_base() -> int:
    """First sequence number of a publisher: wall-clock microseconds, so a restarted node counts on upwards."""
    return time.time_ns() // 1000
