"""An emulated ODrive axis driving a parallel gripper, speaking CANSimple on a python-can bus.

It answers what the driver sends (axis state, controller mode, limits, input position, clear errors, e-stop)
and sends what a configured ODrive 0.6 sends cyclically: the heartbeat (100 ms), encoder estimates and Iq
(10 ms). The motor follows its input position under the velocity limit; an object between the jaws stops it
at a contact position, where Iq grows with the position error up to the current limit. Faults: a silent
heartbeat, an axis error, error frames, a node that goes mute. In-process on the virtual bus for tests::

    with OdriveEmulator(channel="gripper-test") as emu: ...

or on a real or virtual socketcan interface (``ip link add dev vcan0 type vcan``)::

    python -m dpaftg_ctrl.drivers.can_gripper.emulator --interface socketcan --channel vcan0 --node-id 0
"""

from __future__ import annotations

import argparse
import contextlib
import math
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can

from .cansimple import (
    AxisState,
    CanDecodeError,
    ClearErrors,
    EncoderEstimates,
    Estop,
    Heartbeat,
    InputMode,
    Iq,
    OdriveError,
    SetAxisState,
    SetControllerMode,
    SetInputPos,
    SetLimits,
    decode,
)

__all__ = ["OdriveEmulator", "emulate_device", "main"]


class OdriveEmulator:
    def __init__(self, channel: str = "dpaftg-can", node_id: int = 0, interface: str = "virtual", *,
                 heartbeat_period: float = 0.1, feedback_period: float = 0.01, tick: float = 0.002,
                 position: float = 0.0, closing_direction: float = -1.0, position_gain: float = 25.0,
                 contact_gain: float = 2.0, max_catch_up_s: float = 1.0) -> None:
        """The cyclic messages keep their rates on a fixed schedule (as the ODrive's own timers): a stall of
        the emulator's thread up to ``max_catch_up_s`` is made up for at once, a longer one skipped
        (``skipped`` feedback cycles)."""
        self.node_id = node_id
        self.max_catch_up_s = float(max_catch_up_s)
        self.skipped = 0
        self.heartbeat_period = heartbeat_period
        self.feedback_period = feedback_period
        self.tick = tick
        self.closing_direction = math.copysign(1.0, closing_direction)
        self.position_gain = position_gain  # 1/s: velocity demand per turn of position error
        self.contact_gain = contact_gain  # A per turn of position error against an object
        self._bus = can.Bus(interface=interface, channel=channel)
        self._lock = threading.Lock()
        self.axis_state = AxisState.IDLE
        self.axis_error = 0
        self.control_mode = 3
        self.input_mode = int(InputMode.PASSTHROUGH)
        self.pos = float(position)
        self.vel = 0.0
        self.input_pos = float(position)
        self.vel_limit = 10.0
        self.current_limit = 10.0
        self.iq = 0.0
        self.contact: float | None = None
        self.heartbeat_enabled = True
        self.muted = False
        self.received: list[object] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- scenario control -----------------------------------------------------------------------------
    def set_object(self, contact_position: float | None) -> None:
        """An object that stops the closing jaws at this motor position (turns); None removes it."""
        with self._lock:
            self.contact = contact_position

    def stop_heartbeat(self) -> None:
        with self._lock:
            self.heartbeat_enabled = False

    def resume_heartbeat(self) -> None:
        with self._lock:
            self.heartbeat_enabled = True

    def mute(self, muted: bool = True) -> None:
        """Send nothing at all (a node without power or a broken cable); still listens."""
        with self._lock:
            self.muted = muted

    def inject_error(self, code: int = int(OdriveError.DRV_FAULT)) -> None:
        """Raise an axis error: the axis disarms to IDLE, as the firmware does."""
        with self._lock:
            self.axis_error |= int(code)
            self.axis_state = AxisState.IDLE

    def send_error_frame(self) -> None:
        self._bus.send(can.Message(is_error_frame=True, arbitration_id=0x4, data=bytes(8), is_extended_id=False))

    def send_raw(self, msg: can.Message) -> None:
        """Put any frame on the bus (fuzzing)."""
        self._bus.send(msg)

    # -- lifecycle ----------------------------------------------------------------------------------------
    def start(self) -> OdriveEmulator:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"odrive-emu-{self.node_id}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self._bus.shutdown()

    def __enter__(self) -> OdriveEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the firmware -----------------------------------------------------------------------------------
    def _handle(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        try:
            node, m = decode(msg.arbitration_id, msg.data, is_remote=msg.is_remote_frame,
                             is_extended=msg.is_extended_id)
        except CanDecodeError:
            return
        if node != self.node_id:
            return
        with self._lock:
            self.received.append(m)
            if isinstance(m, SetAxisState):
                if m.requested_state == AxisState.CLOSED_LOOP_CONTROL:
                    if self.axis_error == 0:  # an axis with an active error refuses to arm
                        self.axis_state = AxisState.CLOSED_LOOP_CONTROL
                        self.input_pos = self.pos
                elif m.requested_state == AxisState.IDLE:
                    self.axis_state = AxisState.IDLE
            elif isinstance(m, SetInputPos):
                self.input_pos = m.input_pos
            elif isinstance(m, SetLimits):
                self.vel_limit, self.current_limit = abs(m.velocity_limit), abs(m.current_limit)
            elif isinstance(m, SetControllerMode):
                self.control_mode, self.input_mode = m.control_mode, m.input_mode
            elif isinstance(m, ClearErrors):
                self.axis_error = 0
            elif isinstance(m, Estop):
                self.axis_error |= int(OdriveError.ESTOP_REQUESTED)
                self.axis_state = AxisState.IDLE

    def _physics(self, dt: float) -> None:
        with self._lock:
            if self.axis_state != AxisState.CLOSED_LOOP_CONTROL:
                self.vel = 0.0
                self.iq = 0.0
                return
            demand = max(-self.vel_limit, min(self.vel_limit, self.position_gain * (self.input_pos - self.pos)))
            new_pos = self.pos + demand * dt
            d = self.closing_direction
            if self.contact is not None and d * (new_pos - self.contact) > 0 and d * demand > 0:
                new_pos = self.contact if d * (self.pos - self.contact) <= 0 else self.pos
                self.vel = (new_pos - self.pos) / dt
                self.pos = new_pos
                error = abs(self.input_pos - self.pos)
                self.iq = d * min(self.current_limit, self.contact_gain * error)
                return
            self.vel = demand
            self.pos = new_pos
            self.iq = 0.02 * demand + (0.3 * math.copysign(1.0, demand) if abs(demand) > 1e-3 else 0.0)

    def _send(self, *messages: object) -> None:
        for m in messages:
            arb, data = m.frame(self.node_id)  # type: ignore[attr-defined]
            with contextlib.suppress(can.CanError):
                self._bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))

    def _run(self) -> None:
        next_tick = next_hb = next_fb = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            timeout = max(0.0, min(next_tick, next_hb, next_fb) - now)
            try:
                msg = self._bus.recv(timeout=timeout)
            except can.CanError:
                msg = None
            if msg is not None:
                self._handle(msg)
            now = time.perf_counter()
            if now >= next_tick:
                self._physics(self.tick)
                next_tick = max(next_tick + self.tick, now - 10 * self.tick)
            with self._lock:
                muted, hb_on = self.muted, self.heartbeat_enabled
                hb = Heartbeat(self.axis_error, int(self.axis_state), 0, abs(self.input_pos - self.pos) < 1e-3)
                fb = (EncoderEstimates(self.pos, self.vel), Iq(self.iq, self.iq))
            if now >= next_hb:
                next_hb = self._next(next_hb, self.heartbeat_period, now)
                if hb_on and not muted:
                    self._send(hb)
            if now >= next_fb:
                next_fb = self._next(next_fb, self.feedback_period, now, count=True)
                if not muted:
                    self._send(*fb)

    def _next(self, due: float, period: float, now: float, count: bool = False) -> float:
        """The next due time of a cyclic message sent now for ``due``: one period on, or from now after a
        stall longer than max_catch_up_s."""
        if now - due > self.max_catch_up_s:
            if count:
                self.skipped += int((now - due) / period)
            return now + period
        return due + period


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Emulated ODrive (CANSimple) gripper axis")
    parser.add_argument("--interface", default="socketcan")
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--node-id", type=int, default=0)
    parser.add_argument("--object", type=float, default=None, help="contact position of an object (turns)")
    args = parser.parse_args(argv)
    with OdriveEmulator(args.channel, args.node_id, args.interface) as emu:
        emu.set_object(args.object)
        print(f"ODrive node {args.node_id} on {args.interface}:{args.channel}", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def emulate_device(config: Any, stack: contextlib.ExitStack, workdir: Path) -> Any:
    """Start an in-process ODrive emulator on a virtual bus for ``config``; return the config using that bus."""
    channel = f"dpaftg-emulated-{config.name}"
    emu = stack.enter_context(OdriveEmulator(channel, config.node_id, "virtual",
                                             feedback_period=1.0 / config.encoder_rate_hz,
                                             position=config.calibration.open_position))
    emu.closing_direction = math.copysign(1.0, config.calibration.closed_position - config.calibration.open_position)
    return config.model_copy(update={"interface": "virtual", "channel": channel})
