"""Wall time and simulated time behind one interface.

Everything in the cell that needs "now" asks the cell's Clock, never ``time.time()`` directly, so that a
simulated run is deterministic and can go faster (or slower) than real time.
"""

from __future__ import annotations

import abc
import threading
import time

__all__ = ["Clock", "SimClock", "WallClock"]


class Clock(abc.ABC):
    @abc.abstractmethod
    def now(self) -> float:
        """Seconds since an arbitrary epoch, monotonic."""

    @abc.abstractmethod
    def sleep_until(self, t: float) -> None:
        """Wait until ``now() >= t`` (wall clock), or advance to ``t`` (simulated clock driven by the caller)."""

    @property
    @abc.abstractmethod
    def simulated(self) -> bool: ...


class WallClock(Clock):
    """Monotonic host time. ``sleep_until`` sleeps coarsely, then spins for the last half millisecond."""

    def __init__(self, spin_s: float = 5e-4) -> None:
        self._t0 = time.perf_counter()
        self._spin_s = spin_s

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def sleep_until(self, t: float) -> None:
        while True:
            remaining = t - self.now()
            if remaining <= 0:
                return
            if remaining > self._spin_s:
                time.sleep(remaining - self._spin_s)
            # else spin: time.sleep's granularity would cost a good part of a millisecond

    @property
    def simulated(self) -> bool:
        return False


class SimClock(Clock):
    """Simulated time, advanced only by its owner (the lockstep runtime or the physics stepper)."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance(self, dt: float) -> float:
        if not dt >= 0:
            raise ValueError(f"SimClock.advance: dt must be >= 0, got {dt}")
        with self._lock:
            self._t += dt
            return self._t

    def set(self, t: float) -> None:
        with self._lock:
            if t < self._t:
                raise ValueError(f"SimClock.set: time may not go back ({t} < {self._t})")
            self._t = float(t)

    def sleep_until(self, t: float) -> None:
        with self._lock:
            if t > self._t:
                self._t = float(t)

    @property
    def simulated(self) -> bool:
        return True
