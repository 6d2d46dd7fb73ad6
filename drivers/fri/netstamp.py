"""Kernel receive stamps of UDP datagrams (Linux ``SO_TIMESTAMPNS``), for reply latencies that do not include
the reader's own scheduling delay."""

from __future__ import annotations

import socket
import struct

__all__ = ["ANCILLARY_SPACE", "enable_kernel_timestamps", "kernel_rx_time"]

# Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS, not exported by Python 3.11): a struct timespec, CLOCK_REALTIME
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")
ANCILLARY_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def enable_kernel_timestamps(sock: socket.socket) -> bool:
    """Ask for the kernel's receive stamp with every datagram; False where the platform has none."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        return True
    except OSError:
        return False


def kernel_rx_time(ancdata: list[tuple[int, int, bytes]]) -> float | None:
    """The kernel's receive stamp (wall clock, s) in ``recvmsg``'s ancillary data, if there is one."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec + 1e-9 * nsec
    return None
