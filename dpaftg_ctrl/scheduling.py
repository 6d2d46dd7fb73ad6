"""Real-time scheduling of the calling thread, where the OS permits it (one place for every process of a cell)."""

from __future__ import annotations

import os

__all__ = ["set_fifo"]


def set_fifo(priority: int) -> str | None:
    """Put the calling thread on SCHED_FIFO ``priority`` (Linux; threads it starts afterwards inherit it).

    Returns None on success, else why it was refused (no CAP_SYS_NICE or rtprio limit, not Linux, a bad
    priority); the caller decides how loudly to say so and goes on at normal priority.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError, ValueError) as exc:
        return str(exc) or type(exc).__name__
    return None
