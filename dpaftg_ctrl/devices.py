"""The four device interfaces: Robot, ForceSensor, Camera, Gripper.

Every driver (simulated or real) implements one of these. The contract, checked for every implementation by
the conformance suite in ``tests/conformance``:

Lifecycle
    ``connect()`` opens the device and starts whatever background I/O it needs; ``close()`` stops it and
    releases every resource. Both are idempotent. A device is a context manager (connect on enter, close on
    exit, also on exceptions). Calls other than ``connect``, ``close``, ``health`` and ``name`` on a closed
    device raise :class:`DeviceNotConnectedError`.

"Latest" sample
    ``read()`` never blocks on I/O: it returns the newest complete sample that has arrived, or ``None`` when
    none has arrived yet since ``connect()``. Two calls without new data return the same object. Samples are
    immutable and time-stamped on the cell clock (``stamp``), plus the device's own time (``device_stamp``).

Every sample (capture)
    ``read()`` is for a control loop, which wants the newest sample only; a recorder that polled it would keep
    whatever its polls happen to catch (under load, a fraction of a 200 Hz or 1 kHz stream). So every device
    also hands over every sample it produces: after ``start_capture()`` the thread that receives the samples
    (or the simulator's step) puts each one, as it arrives, into a bounded, lock-protected queue
    (:class:`SampleQueue`), and ``drain()`` returns what arrived since the previous call, oldest first, each
    sample with its own ``stamp``, none twice. A full queue drops its oldest sample and counts it in
    ``health().errors["capture_overflow"]`` (never silently); ``stop_capture()`` (and ``close()``) stops
    keeping them. ``drain()`` on a device that is not capturing starts the capture and returns ``[]``. A driver
    whose samples arrive in another process (FRI's reply loop) keeps the queue where they arrive and
    implements ``_start_capture`` / ``_drain`` with the same rules; its losses go to the same counter.

Commands
    ``command_*`` validate their argument (shape, finiteness, bounds) and raise ``ValueError`` without
    commanding anything when it is bad. ``stop()`` brings the device to a controlled stop (a robot ramps its
    velocity to zero within its acceleration limits, a gripper holds) and is always safe to call.

Threads
    ``read()``, ``drain()`` and ``health()`` are thread-safe and may be called from any thread (``drain()`` by
    one consumer: a sample goes to whoever drains first). ``command_*`` and ``stop()`` are meant for one
    controlling thread; ``stop()`` may also be called from any thread (e-stop).

Health
    ``health()`` reports whether the device is connected, the age of the newest sample on the cell clock,
    named error counters (dropped packets, decode errors, ...) and a driver-specific state string.
"""

from __future__ import annotations

import abc
import threading
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import numpy as np

from dpaftg_ctrl.clock import Clock
from dpaftg_ctrl.types import Frame, GripperCommand, GripperState, JointState, Wrench, as_vector

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig
    from dpaftg_ctrl.world import WorldHooks

__all__ = [
    "Camera",
    "Device",
    "DeviceContext",
    "DeviceError",
    "DeviceHealth",
    "DeviceNotConnectedError",
    "ErrorCounters",
    "ForceSensor",
    "Gripper",
    "LatestSample",
    "Robot",
    "SampleQueue",
]


@dataclass
class DeviceContext:
    """What a driver factory gets besides its own config: the clock, the cell's config, shared resources.

    ``shared(key, build)`` returns one object per key for the whole cell (the PyBullet world that all sim
    devices live in, a CAN bus shared by several nodes); the cell closes each at the end. A simulated world
    offers the runtime its hooks with ``offer_world`` (one world per cell).
    """

    clock: Clock
    cfg: CellConfig | None = None
    resources: dict[str, Any] = field(default_factory=dict)
    world: WorldHooks | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def shared(self, key: str, build: Callable[[], Any]) -> Any:
        with self._lock:
            if key not in self.resources:
                self.resources[key] = build()
            return self.resources[key]

    def offer_world(self, hooks: WorldHooks) -> None:
        """Register the simulated world's hooks; a second, different world in one cell is refused."""
        if self.world is not None and self.world is not hooks:
            raise ValueError("a cell has one simulated world; another one offered its hooks")
        self.world = hooks


class DeviceError(RuntimeError):
    """A device failed in a way its caller must handle (lost connection, fault state)."""


class DeviceNotConnectedError(DeviceError):
    """A call that needs an open device was made before ``connect()`` or after ``close()``."""


@dataclass(frozen=True)
class DeviceHealth:
    connected: bool
    age_s: float | None  # age of the newest sample on the cell clock; None when there is none
    errors: Mapping[str, int] = field(default_factory=dict)
    state: str = ""
    detail: Mapping[str, Any] = field(default_factory=dict)

    def is_stale(self, limit_s: float) -> bool:
        return self.age_s is None or self.age_s > limit_s


class ErrorCounters:
    """Thread-safe named counters for a driver's health report."""

    def __init__(self, *names: str) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = dict.fromkeys(names, 0)

    def inc(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + n

    def __getitem__(self, name: str) -> int:
        with self._lock:
            return self._counts.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)


T = TypeVar("T")


class LatestSample(Generic[T]):
    """A single-slot, thread-safe mailbox holding the newest sample (writer: the I/O thread)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: T | None = None
        self._count = 0

    def put(self, value: T) -> None:
        with self._lock:
            self._value = value
            self._count += 1

    def get(self) -> T | None:
        with self._lock:
            return self._value

    @property
    def count(self) -> int:
        with self._lock:
            return self._count

    def clear(self) -> None:
        with self._lock:
            self._value = None


def _capacity(n: int) -> int:
    if int(n) != n or n < 1:
        raise ValueError(f"a capture queue's capacity must be a whole number >= 1, got {n}")
    return int(n)


class SampleQueue(Generic[T]):
    """Every sample a device produced while it captures: a bounded FIFO, lock-protected, filled by the thread
    that receives the samples (``put``) and emptied by a recorder (``drain``).

    Closed (the default) it keeps nothing, so a device nobody records costs one check per sample. When full, a
    new sample drops the oldest one and counts it in ``overflowed``; ``lost(n)`` counts samples a driver knows
    it lost before they reached the queue (a ring in shared memory overwritten, say)."""

    def __init__(self, capacity: int) -> None:
        self.default_capacity = self.capacity = _capacity(capacity)
        self._lock = threading.Lock()
        self._items: deque[T] = deque()
        self._open = False
        self._overflowed = 0

    @property
    def active(self) -> bool:
        return self._open

    def open(self, capacity: int | None = None) -> None:
        """Keep every sample from now on, at most ``capacity`` (default: the queue's own) at a time; what was
        kept before is dropped, uncounted (it is no episode's)."""
        with self._lock:
            self.capacity = self.default_capacity if capacity is None else _capacity(capacity)
            self._items.clear()
            self._open = True

    def close(self) -> None:
        with self._lock:
            self._items.clear()
            self._open = False

    def put(self, sample: T) -> None:
        if not self._open:  # unlocked fast path: a stale answer only delays the first kept sample
            return
        with self._lock:
            if not self._open:
                return
            if len(self._items) >= self.capacity:
                self._items.popleft()
                self._overflowed += 1
            self._items.append(sample)

    def drain(self) -> list[T]:
        """Every sample kept since the previous call, oldest first."""
        with self._lock:
            out = list(self._items)
            self._items.clear()
            return out

    def lost(self, n: int) -> None:
        if n > 0:
            with self._lock:
                self._overflowed += int(n)

    @property
    def overflowed(self) -> int:
        """Samples dropped since the device was made (a full queue, or lost on their way to it)."""
        with self._lock:
            return self._overflowed


class Device(abc.ABC):
    """Common lifecycle of every device. Subclasses implement ``_open``, ``_close`` and the reads, and put every
    sample they publish into ``self.samples`` (or implement ``_start_capture`` / ``_drain`` themselves)."""

    kind: str = "device"
    # samples the capture queue holds: seconds of the device's stream that a recorder may fall behind by
    sample_capacity: int = 4096

    def __init__(self, name: str, clock: Clock) -> None:
        self.name = name
        self.clock = clock
        self._connected = False
        self._lifecycle_lock = threading.Lock()
        self.errors = ErrorCounters()
        self.samples: SampleQueue[Any] = SampleQueue(self.sample_capacity)

    # -- lifecycle --------------------------------------------------------------------------------
    def connect(self) -> None:
        with self._lifecycle_lock:
            if self._connected:
                return
            self._open()
            self._connected = True

    def close(self) -> None:
        with self._lifecycle_lock:
            if not self._connected:
                return
            self._connected = False
            self._close()
            self.stop_capture()

    @property
    def connected(self) -> bool:
        return self._connected

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require_connected(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError(f"{self.kind} '{self.name}' is not connected")

    @abc.abstractmethod
    def _open(self) -> None: ...

    @abc.abstractmethod
    def _close(self) -> None: ...

    # -- capture: every sample, for a recorder -----------------------------------------------------
    @property
    def capturing(self) -> bool:
        return self.samples.active

    def start_capture(self, capacity: int | None = None) -> None:
        """Keep every sample from now on, for ``drain()`` (what was kept before is dropped); ``capacity``: the
        most samples kept between two drains (default ``sample_capacity``; beyond, the oldest are dropped and
        counted)."""
        self._require_connected()
        self._start_capture(capacity)

    def stop_capture(self) -> None:
        """Stop keeping samples (safe on a closed device)."""
        self._stop_capture()

    def drain(self) -> list[Any]:
        """Every sample since the previous ``drain()`` (or ``start_capture()``), oldest first, each once. On a
        device that is not capturing: starts the capture and returns ``[]``."""
        self._require_connected()
        if not self.capturing:
            self._start_capture(None)
            return []
        return self._drain()

    def _start_capture(self, capacity: int | None) -> None:
        self.samples.open(capacity)

    def _stop_capture(self) -> None:
        self.samples.close()

    def _drain(self) -> list[Any]:
        return self.samples.drain()

    # -- health -----------------------------------------------------------------------------------
    def _latest_stamp(self) -> float | None:
        """Stamp of the newest sample, for the age in ``health()``. Override when ``read`` is costly."""
        sample = self._peek()
        return None if sample is None else sample.stamp

    def _peek(self) -> Any:
        return None

    def _state(self) -> str:
        return "connected" if self._connected else "closed"

    def _detail(self) -> dict[str, Any]:
        return {}

    def health(self) -> DeviceHealth:
        stamp = self._latest_stamp() if self._connected else None
        age = None if stamp is None else max(0.0, self.clock.now() - stamp)
        errors = {**self.errors.snapshot(), "capture_overflow": self.samples.overflowed}
        return DeviceHealth(self._connected, age, errors, self._state(), self._detail())


class Robot(Device):
    """A joint-velocity-commanded arm. ``dof`` joints, limits from the robot model."""

    kind = "robot"
    sample_capacity = 8192  # 8 s at FRI's fastest send period (1 ms)

    def __init__(self, name: str, clock: Clock, dof: int, velocity_limits: np.ndarray) -> None:
        super().__init__(name, clock)
        self.dof = dof
        self.velocity_limits = as_vector(velocity_limits, "velocity_limits", dof)

    def read(self) -> JointState | None:
        self._require_connected()
        return self._read()

    def _peek(self) -> Any:
        return self._read()

    def command_velocity(self, qd: np.ndarray) -> None:
        """Command joint velocities (rad/s). Refuses NaN, wrong shape, or values beyond the velocity limit.

        This is the last line of defence, not the safety filter: a command here has already been filtered.
        """
        self._require_connected()
        qd = as_vector(qd, f"{self.name}: joint velocity command", self.dof)
        over = np.abs(qd) > self.velocity_limits * (1 + 1e-9)
        if np.any(over):
            raise ValueError(f"{self.name}: joint velocity command {qd} beyond the limits "
                             f"{self.velocity_limits} at joints {np.flatnonzero(over).tolist()}")
        self._command_velocity(qd)

    def stop(self) -> None:
        if self._connected:
            self._stop()

    @abc.abstractmethod
    def _read(self) -> JointState | None: ...

    @abc.abstractmethod
    def _command_velocity(self, qd: np.ndarray) -> None: ...

    @abc.abstractmethod
    def _stop(self) -> None: ...


class ForceSensor(Device):
    """A 6-axis force/torque sensor. ``tare()`` zeroes the current reading (software bias).

    ``drain()`` (every device's) keeps the sensor's native rate (1 kHz) for a recorder while the control loop
    reads only the newest sample.
    """

    kind = "force_sensor"
    sample_capacity = 8192  # 8 s at 1 kHz

    def read(self) -> Wrench | None:
        self._require_connected()
        return self._read()

    def _peek(self) -> Any:
        return self._read()

    def tare(self) -> None:
        self._require_connected()
        self._tare()

    @abc.abstractmethod
    def _read(self) -> Wrench | None: ...

    @abc.abstractmethod
    def _tare(self) -> None: ...


class Camera(Device):
    """A colour (optionally depth) camera. ``read()`` returns the newest frame, never waits for one."""

    kind = "camera"
    sample_capacity = 64  # 2 s at 30 fps (a 640x480 colour frame is 0.9 MB)

    def __init__(self, name: str, clock: Clock, width: int, height: int) -> None:
        super().__init__(name, clock)
        self.width = width
        self.height = height

    def read(self) -> Frame | None:
        self._require_connected()
        return self._read()

    def _peek(self) -> Any:
        return self._read()

    @abc.abstractmethod
    def _read(self) -> Frame | None: ...


class Gripper(Device):
    """A parallel gripper commanded by opening width."""

    kind = "gripper"

    def __init__(self, name: str, clock: Clock, max_width: float) -> None:
        super().__init__(name, clock)
        self.max_width = float(max_width)

    def read(self) -> GripperState | None:
        self._require_connected()
        return self._read()

    def _peek(self) -> Any:
        return self._read()

    def command(self, cmd: GripperCommand) -> None:
        self._require_connected()
        if not isinstance(cmd, GripperCommand):
            raise ValueError(f"{self.name}: expected a GripperCommand, got {type(cmd).__name__}")
        if cmd.width > self.max_width + 1e-9:
            raise ValueError(f"{self.name}: width {cmd.width} m beyond the maximum {self.max_width} m")
        self._command(cmd)

    def stop(self) -> None:
        if self._connected:
            self._stop()

    @abc.abstractmethod
    def _read(self) -> GripperState | None: ...

    @abc.abstractmethod
    def _command(self, cmd: GripperCommand) -> None: ...

    @abc.abstractmethod
    def _stop(self) -> None: ...
