"""A push button on the gripper's CAN bus: the start/stop signal of a hand-guided recording (``dpaftg record``).

The contract (docs/lab-demonstrations.md): a small CAN node in the gripper's handle sends a standard frame with
the configured identifier whenever the button changes, data byte 0 = 1 pressed, 0 released (further bytes are
ignored). Pick an identifier no ODrive uses (CANSimple uses ``node_id << 5 | command``, so ids below
``(max node id + 1) << 5`` are taken). Each press (a 0 -> 1 edge, or the first 1 seen) counts once.

The bus is opened on its own (python-can ``Bus`` with a filter on that identifier): socketcan delivers every
frame to every socket on the interface, and python-can's ``virtual`` interface every frame to every bus of
the channel in the process, so the gripper driver keeps its own bus.
"""

from __future__ import annotations

import threading
from typing import Any

import can

__all__ = ["CanButton", "open_button"]


class CanButton:
    def __init__(self, interface: str, channel: str, arbitration_id: int, bitrate: int | None = None) -> None:
        if not 0 <= arbitration_id <= 0x7FF:
            raise ValueError(f"button CAN id {arbitration_id:#x} is not a standard (11-bit) identifier")
        self.arbitration_id = arbitration_id
        kw: dict[str, Any] = {"interface": interface, "channel": channel,
                              "can_filters": [{"can_id": arbitration_id, "can_mask": 0x7FF, "extended": False}]}
        if bitrate is not None and interface != "virtual":
            kw["bitrate"] = bitrate
        self._bus = can.Bus(**kw)
        self._lock = threading.Lock()
        self._presses = 0
        self._down = False
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"can-button-{arbitration_id:#x}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._halt.is_set():
            try:
                msg = self._bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError):
                continue
            if msg is None or msg.is_error_frame or msg.arbitration_id != self.arbitration_id or not msg.data:
                continue
            down = msg.data[0] != 0
            with self._lock:
                if down and not self._down:
                    self._presses += 1
                self._down = down

    def presses(self) -> int:
        """Presses since the last call."""
        with self._lock:
            n, self._presses = self._presses, 0
            return n

    def close(self) -> None:
        self._halt.set()
        self._thread.join(timeout=1.0)
        self._bus.shutdown()


def open_button(gripper_config: Any, arbitration_id: int) -> CanButton:
    """The button on ``gripper_config``'s bus (a CanGripperConfig: its interface, channel and bitrate)."""
    return CanButton(gripper_config.interface, gripper_config.channel, arbitration_id, gripper_config.bitrate)
