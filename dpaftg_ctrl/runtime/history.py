"""Control-rate history of joints, wrenches and gripper widths, from which the slow observation is built.

Fixed-size ring buffers (no growth over a long run); ``append`` is called by the control loop, ``window`` by
the planner (any thread): both take a short lock, ``window`` returns copies.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["SensorHistory"]


class SensorHistory:
    """Rows of (t, q per robot, wrench per sensor, width per gripper), the newest ``capacity`` kept."""

    def __init__(self, robots: Mapping[str, int], sensors: Sequence[str], grippers: Sequence[str],
                 capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"SensorHistory: capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._lock = threading.Lock()
        self._t = np.zeros(self.capacity)
        self._q = {name: np.zeros((self.capacity, dof)) for name, dof in robots.items()}
        self._w = {name: np.zeros((self.capacity, 6)) for name in sensors}
        self._g = {name: np.zeros((self.capacity, 1)) for name in grippers}
        self._n = 0  # rows ever appended

    def clear(self) -> None:
        with self._lock:
            self._n = 0

    def __len__(self) -> int:
        return min(self._n, self.capacity)

    def append(self, t: float, q: Mapping[str, np.ndarray], wrenches: Mapping[str, np.ndarray],
               widths: Mapping[str, float]) -> None:
        with self._lock:
            i = self._n % self.capacity
            self._t[i] = t
            for name, arr in self._q.items():
                arr[i] = q[name]
            for name, arr in self._w.items():
                arr[i] = wrenches[name]
            for name, arr in self._g.items():
                arr[i, 0] = widths[name]
            self._n += 1

    def window(self, steps: int, stride: int = 1) -> tuple[np.ndarray, dict[str, np.ndarray],
                                                            dict[str, np.ndarray], dict[str, np.ndarray]]:
        """The newest ``steps`` rows, every ``stride``-th, oldest first; padded with the oldest row at start.

        Returns (stamps, joint history, wrench history, gripper history). Raises if no row exists yet.
        """
        if steps < 1 or stride < 1:
            raise ValueError(f"window: steps and stride must be >= 1, got {steps}, {stride}")
        with self._lock:
            n = self._n
            if n == 0:
                raise RuntimeError("SensorHistory.window: no samples yet")
            oldest = max(0, n - self.capacity)
            rows = n - 1 - stride * np.arange(steps - 1, -1, -1)
            rows = np.maximum(rows, oldest) % self.capacity
            t = self._t[rows].copy()
            q = {k: v[rows].copy() for k, v in self._q.items()}
            w = {k: v[rows].copy() for k, v in self._w.items()}
            g = {k: v[rows].copy() for k, v in self._g.items()}
        return t, q, w, g
