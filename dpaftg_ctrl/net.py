"""Small network helpers shared by the emulators, the benchmarks and the CLI."""

from __future__ import annotations

import socket

__all__ = ["free_udp_port"]


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago (bound, read and released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
