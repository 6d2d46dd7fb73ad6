"""The FRI controller emulator for one arm of a cell, started on loopback (``dpaftg check-hw --emulate``):
the emulator of the driver table's ``kuka_fri`` row (``dpaftg_ctrl.registry``)."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.drivers.fri.emulator import FriControllerEmulator
from dpaftg_ctrl.net import free_udp_port

__all__ = ["emulate_device", "start_emulator"]


def start_emulator(config: Any, stack: contextlib.ExitStack, *, host: str = "127.0.0.1", catch_up_s: float = 0.0
                   ) -> tuple[FriControllerEmulator, Any]:
    """The emulator for ``config`` (a KukaFriConfig) on ``host``, sending to a free loopback port the driver
    then binds, entered on ``stack``; and the config pointing at it. ``catch_up_s``: FriControllerEmulator's."""
    port = free_udp_port()
    q0 = np.array(config.initial_q) if config.initial_q is not None else np.zeros(7)
    emulator = FriControllerEmulator(("127.0.0.1", port), version=config.fri_version, bind=(host, 0),
                                     send_period_ms=config.send_period_ms, initial_q=q0, stage_cycles=3,
                                     catch_up_s=catch_up_s)
    stack.enter_context(emulator)
    return emulator, config.model_copy(update={"bind_host": "127.0.0.1", "port": port, "controller_host": host})


def emulate_device(config: Any, stack: contextlib.ExitStack, workdir: Path) -> Any:
    """The registry's emulator hook: :func:`start_emulator` on 127.0.0.1; the config pointing at it."""
    return start_emulator(config, stack)[1]
