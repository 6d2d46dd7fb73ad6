"""The ATI Net F/T driver in the conformance suite, against its emulator on loopback (real UDP, real time)."""

from __future__ import annotations

import time
from contextlib import contextmanager

from harness import Harness, HarnessFactory

from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.devices import DeviceContext
from dpaftg_ctrl.drivers.ati.config import AtiNetFtConfig
from dpaftg_ctrl.drivers.ati.emulator import AtiRdtEmulator
from dpaftg_ctrl.drivers.ati.sensor import AtiNetFtSensor


@contextmanager
def ati_harness():
    with AtiRdtEmulator(rate_hz=1000, noise=0.01) as emu:
        emu.set_load([2.0, -1.0, 12.0, 0.05, 0.02, -0.1])
        cfg = AtiNetFtConfig(name="chisel_ft", robot="chisel_arm", host="127.0.0.1", port=emu.port,
                             calibration_xml=emu.xml_url)
        sensor = AtiNetFtSensor(cfg, DeviceContext(clock=WallClock()))
        try:
            yield Harness(sensor, advance=time.sleep, static=True, static_tolerance=0.1)
        finally:
            sensor.close()


HARNESSES = {"force_sensor": [HarnessFactory("ati_netft", ati_harness)]}
