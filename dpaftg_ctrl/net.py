"""Small network helpers shared by the emulators, the benchmarks and the CLI."""

from __future__ import annotations

import itertools
import socket

__all__ = ["free_udp_port", "loopback_host"]

_LOOPBACK_HOSTS = itertools.cycle(range(2, 255))


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago (bound, read and released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def loopback_host() -> str:
    """A loopback address of its own (127.0.0.2 to .254, handed out in turn) for an emulated controller: a
    cell file refuses two arms behind one controller address."""
    return f"127.0.0.{next(_LOOPBACK_HOSTS)}"
