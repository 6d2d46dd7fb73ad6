"""The CAN gripper driver in the conformance suite, against the ODrive emulator on python-can's virtual bus."""

from __future__ import annotations

import itertools
import time
from contextlib import contextmanager

from harness import Harness, HarnessFactory

from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.devices import DeviceContext
from dpaftg_ctrl.drivers.can_gripper.config import CanGripperConfig
from dpaftg_ctrl.drivers.can_gripper.emulator import OdriveEmulator
from dpaftg_ctrl.drivers.can_gripper.gripper import CanGripper

_channels = itertools.count()


@contextmanager
def can_gripper_harness():
    channel = f"conformance-can-{next(_channels)}"
    with OdriveEmulator(channel=channel, node_id=0) as emu:
        cfg = CanGripperConfig(name="gripper", robot="gripper_arm", interface="virtual", channel=channel)
        gripper = CanGripper(cfg, DeviceContext(clock=WallClock()))
        try:
            yield Harness(gripper, advance=time.sleep, options={"emulator": emu})
        finally:
            gripper.close()


HARNESSES = {"gripper": [HarnessFactory("can_gripper", can_gripper_harness)]}
