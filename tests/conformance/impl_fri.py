"""KukaFriRobot through real UDP against the FRI controller emulator (5 ms send period, FRI 1.x and 2.7)."""

from __future__ import annotations

import socket
import time
from contextlib import contextmanager

from harness import Harness, HarnessFactory

from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.devices import DeviceContext
from dpaftg_ctrl.drivers.fri.config import KukaFriConfig
from dpaftg_ctrl.drivers.fri.emulator import FriControllerEmulator
from dpaftg_ctrl.drivers.fri.robot import KukaFriRobot


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _factory(version: str):
    @contextmanager
    def make():
        port = _free_udp_port()  # the emulator must know where the client listens, across reconnects
        cfg = KukaFriConfig(name=f"fri_{version.replace('.', '_')}", port=port, bind_host="127.0.0.1",
                            controller_host="127.0.0.1", fri_version=version, send_period_ms=5.0)
        robot = KukaFriRobot(cfg, DeviceContext(WallClock()))
        emu = FriControllerEmulator(("127.0.0.1", port), version=version, send_period_ms=5.0, stage_cycles=3)
        try:
            with emu:
                # a real-time driver: time passes by sleeping; it takes commands once the session is active
                yield Harness(robot, advance=time.sleep,
                              ready=lambda dev: dev.health().state == "COMMANDING_ACTIVE")
        finally:
            robot.close()

    return make


HARNESSES = {"robot": [HarnessFactory("kuka_fri_v1", _factory("1")), HarnessFactory("kuka_fri_v2_7", _factory("2.7"))]}
