"""In-memory reference implementations of the four interfaces (tests only: they exercise the suite).

Each publishes a sample per step: the newest for ``read()``, and into the capture queue (``self.samples``) for
``drain()``, as a driver's receive thread does."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
from harness import Harness, HarnessFactory

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.devices import Camera, ForceSensor, Gripper, LatestSample, Robot
from dpaftg_ctrl.types import Frame, GripperCommand, GripperState, Intrinsics, JointState, Wrench


class MemoryRobot(Robot):
    def __init__(self, clock: SimClock) -> None:
        super().__init__("mem_robot", clock, 7, np.full(7, 1.5))
        self.q = np.zeros(7)
        self.qd = np.zeros(7)
        self.latest: LatestSample[JointState] = LatestSample()

    def _open(self) -> None:
        self.latest.clear()

    def _close(self) -> None:
        self.qd[:] = 0

    def step(self, dt: float) -> None:
        self.q = self.q + self.qd * dt
        if self.connected:
            self.latest.put(JointState(self.clock.now(), self.q, self.qd))
            self.samples.put(self.latest.get())

    def _read(self):
        return self.latest.get()

    def _command_velocity(self, qd):
        self.qd = np.array(qd)

    def _stop(self) -> None:
        self.qd[:] = 0


class MemoryForceSensor(ForceSensor):
    def __init__(self, clock: SimClock) -> None:
        super().__init__("mem_ft", clock)
        self.load = np.array([1.0, -2.0, 3.0, 0.1, 0.2, 0.3])
        self.bias = np.zeros(6)
        self.latest: LatestSample[Wrench] = LatestSample()

    def _open(self) -> None:
        self.latest.clear()

    def _close(self) -> None:
        pass

    def step(self, dt: float) -> None:
        if self.connected:
            self.latest.put(Wrench.from_vector(self.clock.now(), self.load - self.bias))
            self.samples.put(self.latest.get())

    def _read(self):
        return self.latest.get()

    def _tare(self) -> None:
        self.bias = self.load.copy()


class MemoryCamera(Camera):
    def __init__(self, clock: SimClock) -> None:
        super().__init__("mem_cam", clock, 32, 24)
        self.n = 0
        self.latest: LatestSample[Frame] = LatestSample()

    def _open(self) -> None:
        self.latest.clear()

    def _close(self) -> None:
        pass

    def step(self, dt: float) -> None:
        if self.connected:
            self.n += 1
            img = np.full((self.height, self.width, 3), self.n % 255, dtype=np.uint8)
            self.latest.put(Frame(self.clock.now(), img, Intrinsics(self.width, self.height, 30, 30, 16, 12),
                                  frame_number=self.n))
            self.samples.put(self.latest.get())

    def _read(self):
        return self.latest.get()


class MemoryGripper(Gripper):
    def __init__(self, clock: SimClock) -> None:
        super().__init__("mem_gripper", clock, 0.08)
        self.width = 0.08
        self.target = 0.08
        self.latest: LatestSample[GripperState] = LatestSample()

    def _open(self) -> None:
        self.latest.clear()

    def _close(self) -> None:
        pass

    def step(self, dt: float) -> None:
        self.width += float(np.clip(self.target - self.width, -0.1 * dt, 0.1 * dt))
        if self.connected:
            self.latest.put(GripperState(self.clock.now(), self.width))
            self.samples.put(self.latest.get())

    def _read(self):
        return self.latest.get()

    def _command(self, cmd: GripperCommand) -> None:
        self.target = cmd.width

    def _stop(self) -> None:
        self.target = self.width


def _factory(cls):
    @contextmanager
    def make():
        clock = SimClock()
        dev = cls(clock)

        def advance(dt: float) -> None:
            clock.advance(dt)
            dev.step(dt)

        try:
            yield Harness(dev, advance)
        finally:
            dev.close()

    return make


HARNESSES = {
    "robot": [HarnessFactory("memory", _factory(MemoryRobot))],
    "force_sensor": [HarnessFactory("memory", _factory(MemoryForceSensor))],
    "camera": [HarnessFactory("memory", _factory(MemoryCamera))],
    "gripper": [HarnessFactory("memory", _factory(MemoryGripper))],
}
