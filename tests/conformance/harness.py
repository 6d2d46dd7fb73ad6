"""What the conformance suite needs from each implementation: the device plus a way to let time pass.

Each ``tests/conformance/impl_*.py`` module defines ``HARNESSES = {"robot": [...], "force_sensor": [...],
"camera": [...], "gripper": [...]}``, lists of ``HarnessFactory`` (a name and a context-manager factory).
A driver joins the suite by adding such a module; ``conftest.py`` discovers them all.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass, field

from dpaftg_ctrl.devices import Device


@dataclass
class Harness:
    device: Device
    # let ``dt`` seconds of device time pass so that new samples arrive (steps a simulator or an emulator,
    # or sleeps for real-time drivers); the device need not be connected
    advance: Callable[[float], None]
    # the scene is static: after tare() a force sensor reads ~0 (within static_tolerance)
    static: bool = True
    static_tolerance: float = 1.0
    options: dict = field(default_factory=dict)
    # the device accepts motion commands (a robot whose controller session comes up after its first sample,
    # like FRI's MONITORING -> COMMANDING_ACTIVE); None: as soon as it has a sample
    ready: Callable[[Device], bool] | None = None


@dataclass(frozen=True)
class HarnessFactory:
    name: str
    make: Callable[[], AbstractContextManager[Harness]]

    def __call__(self) -> AbstractContextManager[Harness]:
        return self.make()


def wait_for_sample(h: Harness, timeout: float = 2.0, step: float = 0.01):
    """Advance until ``read()`` returns a sample; fail after ``timeout`` seconds of device time."""
    t = 0.0
    while t <= timeout:
        sample = h.device.read()
        if sample is not None:
            return sample
        h.advance(step)
        t += step
    raise AssertionError(f"{h.device.name}: no sample within {timeout} s")


def wait_until_ready(h: Harness, timeout: float = 10.0, step: float = 0.01):
    """The newest sample once the device accepts commands; fail after ``timeout`` seconds of device time.

    The timeout is generous because on a loaded machine a driver's helper process can take seconds to start."""
    sample = wait_for_sample(h)
    t = 0.0
    while h.ready is not None and not h.ready(h.device):
        if t > timeout:
            raise AssertionError(f"{h.device.name}: not ready for commands within {timeout} s "
                                 f"(state {h.device.health().state!r})")
        h.advance(step)
        t += step
        sample = h.device.read()
    return sample


def iter_kinds() -> Iterator[str]:
    yield from ("robot", "force_sensor", "camera", "gripper")
