"""The FRI controller emulator for one arm of a cell, started on loopback (``dpaftg check-hw --emulate``):
the emulator of the driver table's ``kuka_fri`` row (``dpaftg_ctrl.registry``)."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.drivers.fri.emulator import FriControllerEmulator
from dpaftg_ctrl.net import free_udp_port

__all__ = ["emulate_device"]


def emulate_device(config: Any, stack: contextlib.ExitStack, workdir: Path) -> Any:
    """Start the emulator for ``config`` (a KukaFriConfig), sending to a free loopback port the driver then
    binds; return the config pointing at it."""
    port = free_udp_port()
    q0 = np.array(config.initial_q) if config.initial_q is not None else np.zeros(7)
    stack.enter_context(FriControllerEmulator(("127.0.0.1", port), version=config.fri_version,
                                              send_period_ms=config.send_period_ms, initial_q=q0, stage_cycles=3))
    return config.model_copy(update={"bind_host": "127.0.0.1", "port": port, "controller_host": "127.0.0.1"})
