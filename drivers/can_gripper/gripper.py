"""Parallel gripper on an ODrive over CAN (CANSimple, python-can), behind the Gripper interface.

``connect()`` opens the bus, waits for the node's heartbeat and encoder estimates, clears old errors, sets
limits and position control, holds the current position and arms the axis (closed loop); it fails with a
clear :class:`DeviceError` if the node does not arm within ``connect_timeout``. One receive thread decodes
every frame: heartbeats (axis state and error), encoder estimates (published as a GripperState, and into the
sample queue while a recorder captures) and Iq (grip force). Frames of other nodes, requests, unhandled
commands, malformed and error frames are counted, never raised. Commands are refused (DeviceError) while the
heartbeat is missing or the axis is faulted or not armed.
"""

from __future__ import annotations

import contextlib
import math
import threading
from typing import Any

import can

from dpaftg_ctrl.devices import DeviceContext, DeviceError, Gripper, LatestSample
from dpaftg_ctrl.timing import StreamMeter
from dpaftg_ctrl.types import GripperCommand, GripperState

from .cansimple import (
    AxisState,
    CanDecodeError,
    ClearErrors,
    ControlMode,
    EncoderEstimates,
    Estop,
    GetError,
    Heartbeat,
    InputMode,
    Iq,
    SetAxisState,
    SetControllerMode,
    SetInputPos,
    SetLimits,
    decode,
    error_names,
    split_id,
)
from .config import CanGripperConfig, WidthCalibration

__all__ = ["CanGripper", "WidthMap"]

COUNTERS = ("frames", "other_node", "remote", "unhandled", "malformed", "error_frames", "bus_errors",
            "heartbeat_timeouts")
DROP_COUNTERS = ("other_node", "remote", "unhandled", "malformed", "error_frames")
BUS_ERROR_HOLD_S = 1.0  # the health state says "bus error" this long after the last one
INPUT_MODES = {"trap_traj": InputMode.TRAP_TRAJ, "pos_filter": InputMode.POS_FILTER,
               "passthrough": InputMode.PASSTHROUGH}


class WidthMap:
    """Opening width (m) <-> motor position (turns), linear between the calibrated closed and open positions."""

    def __init__(self, calibration: WidthCalibration, max_width: float) -> None:
        self.closed = calibration.closed_position
        self.open = calibration.open_position
        self.max_width = max_width
        self.turns_per_metre = (self.open - self.closed) / max_width

    def position(self, width: float) -> float:
        return self.closed + width * self.turns_per_metre

    def width(self, position: float) -> float:
        return (position - self.closed) / self.turns_per_metre

    def width_rate(self, velocity: float) -> float:
        return velocity / self.turns_per_metre


class CanGripper(Gripper):
    def __init__(self, config: CanGripperConfig, context: DeviceContext) -> None:
        super().__init__(config.name, context.clock, config.max_width)
        self.config = config
        self.map = WidthMap(config.calibration, config.max_width)
        for name in COUNTERS:
            self.errors.inc(name, 0)
        self._latest: LatestSample[GripperState] = LatestSample()
        self._meter = StreamMeter()
        self._lock = threading.Lock()
        self._bus: can.BusABC | None = None
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._reset_state()

    def _reset_state(self) -> None:
        self._heartbeat: Heartbeat | None = None
        self._heartbeat_at: float | None = None
        self._pos: float | None = None
        self._vel = 0.0
        self._iq = 0.0
        self._active_errors: GetError | None = None
        self._target_width: float | None = None
        self._target_at = 0.0
        self._current_limit = self.config.current_limit
        self._last_bus_error = -math.inf
        self._heartbeat_missing = False

    # -- lifecycle ----------------------------------------------------------------------------------
    def _open(self) -> None:
        cfg = self.config
        try:
            bus = can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DeviceError(f"gripper '{self.name}': cannot open CAN {cfg.interface}:{cfg.channel}: {exc}") from exc
        self._bus = bus
        self._reset_state()
        self._latest.clear()
        self._meter.reset()
        self._stop_event.clear()
        self._thread = threading.Thread(target=self._receive_loop, name=f"can-{self.name}", daemon=True)
        self._thread.start()
        try:
            self._arm()
        except BaseException:
            self._shutdown()
            raise

    def _arm(self) -> None:
        cfg = self.config
        deadline = self.clock.now() + cfg.connect_timeout
        if not self._wait(lambda: self._heartbeat is not None and self._pos is not None, deadline):
            raise DeviceError(f"gripper '{self.name}': no heartbeat and encoder estimates from node {cfg.node_id} "
                              f"on {cfg.interface}:{cfg.channel} within {cfg.connect_timeout} s (wiring, "
                              f"bitrate, node id, cyclic message rates?)")
        self._send(ClearErrors())
        self._send(SetLimits(cfg.velocity_limit, cfg.current_limit))
        self._send(SetControllerMode(ControlMode.POSITION_CONTROL, INPUT_MODES[cfg.input_mode]))
        with self._lock:
            hold = self._pos
        self._send(SetInputPos(hold))
        self._send(SetAxisState(AxisState.CLOSED_LOOP_CONTROL))
        if not self._wait(self._armed, deadline):
            raise DeviceError(f"gripper '{self.name}': node {cfg.node_id} did not enter closed loop within "
                              f"{cfg.connect_timeout} s: {self._state()}")

    def _wait(self, cond, deadline: float) -> bool:
        while self.clock.now() < deadline:
            if cond():
                return True
            self._stop_event.wait(0.002)
        return bool(cond())

    def _close(self) -> None:
        if self.config.idle_on_close:
            self._quiet_send(SetAxisState(AxisState.IDLE))
        else:
            self._hold()
        self._shutdown()

    def _shutdown(self) -> None:
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    # -- bus I/O --------------------------------------------------------------------------------------
    def _send(self, message: Any) -> None:
        bus = self._bus
        if bus is None:
            raise DeviceError(f"gripper '{self.name}': bus not open")
        arb, data = message.frame(self.config.node_id)
        try:
            bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False), timeout=0.01)
        except (can.CanError, OSError) as exc:
            self.errors.inc("bus_errors")
            self._last_bus_error = self.clock.now()
            raise DeviceError(f"gripper '{self.name}': CAN send of {type(message).__name__} failed: {exc}") from exc

    def _quiet_send(self, message: Any) -> None:
        with contextlib.suppress(DeviceError):
            self._send(message)

    def _receive_loop(self) -> None:
        while not self._stop_event.is_set():
            bus = self._bus
            if bus is None:
                return
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError):
                if self._stop_event.is_set():
                    return
                self.errors.inc("bus_errors")
                self._last_bus_error = self.clock.now()
                self._stop_event.wait(0.01)
                continue
            now = self.clock.now()
            if msg is not None:
                self.handle_frame(msg, now)
            self._check_heartbeat(now)

    def handle_frame(self, msg: can.Message, now: float) -> None:
        """Decode one frame and update the state. Never raises: every frame lands in one counter."""
        if msg.is_error_frame:
            self.errors.inc("error_frames")
            self._last_bus_error = now
            return
        try:
            node, _ = split_id(msg.arbitration_id)
        except CanDecodeError:
            self.errors.inc("malformed")
            return
        if msg.is_extended_id or node != self.config.node_id:
            self.errors.inc("other_node")
            return
        if msg.is_remote_frame:
            self.errors.inc("remote")
            return
        try:
            _, m = decode(msg.arbitration_id, bytes(msg.data))
        except CanDecodeError as exc:
            self.errors.inc("unhandled" if "not handled" in str(exc) else "malformed")
            return
        if isinstance(m, Heartbeat):
            with self._lock:
                self._heartbeat, self._heartbeat_at = m, now
        elif isinstance(m, EncoderEstimates):
            if not (math.isfinite(m.pos_estimate) and math.isfinite(m.vel_estimate)):
                self.errors.inc("malformed")
                return
            with self._lock:
                self._pos, self._vel = m.pos_estimate, m.vel_estimate
            self._publish(now)
        elif isinstance(m, Iq):
            if not math.isfinite(m.iq_measured):
                self.errors.inc("malformed")
                return
            with self._lock:
                self._iq = m.iq_measured
        elif isinstance(m, GetError):
            with self._lock:
                self._active_errors = m
        else:  # a command for our node seen on the bus: another master is talking to it
            self.errors.inc("unhandled")
            return
        self.errors.inc("frames")

    def _check_heartbeat(self, now: float) -> None:
        missing = self._heartbeat_at is not None and now - self._heartbeat_at > self.config.heartbeat_timeout
        if missing and not self._heartbeat_missing:
            self.errors.inc("heartbeat_timeouts")
        self._heartbeat_missing = missing

    def _publish(self, now: float) -> None:
        cfg = self.config
        with self._lock:
            pos, vel, iq, target, target_at = self._pos, self._vel, self._iq, self._target_width, self._target_at
            armed = self._heartbeat is not None and self._heartbeat.axis_state == AxisState.CLOSED_LOOP_CONTROL
        width_raw = self.map.width(pos)
        width = min(max(width_raw, 0.0), self.max_width)
        speed = self.map.width_rate(vel)
        force = abs(iq) * cfg.force_per_amp
        stalled_short = (target is not None and width - target > cfg.grasp_position_error
                         and abs(speed) < cfg.stall_speed and now - target_at > 0.1)
        grasped = armed and (abs(iq) >= cfg.grasp_current or stalled_short)
        state = GripperState(now, width, speed, force, grasped)
        self._latest.put(state)
        self.samples.put(state)  # every state, for a recorder (drain)
        self._meter.record(now)

    # -- state ------------------------------------------------------------------------------------
    def _armed(self) -> bool:
        hb = self._heartbeat
        return hb is not None and hb.axis_error == 0 and hb.axis_state == AxisState.CLOSED_LOOP_CONTROL

    def _fault(self) -> str | None:
        """Why commands are refused now, or None."""
        now = self.clock.now()
        with self._lock:
            hb, hb_at = self._heartbeat, self._heartbeat_at
        if hb is None or hb_at is None:
            return "no heartbeat yet"
        if now - hb_at > self.config.heartbeat_timeout:
            return f"no heartbeat for {now - hb_at:.3f} s"
        if hb.axis_error:
            return "axis error " + ",".join(error_names(hb.axis_error))
        if hb.axis_state != AxisState.CLOSED_LOOP_CONTROL:
            try:
                return f"axis {AxisState(hb.axis_state).name}"
            except ValueError:
                return f"axis state {hb.axis_state}"
        return None

    # -- Gripper --------------------------------------------------------------------------------------
    def _read(self) -> GripperState | None:
        return self._latest.get()

    def _latest_stamp(self) -> float | None:
        sample = self._latest.get()
        return None if sample is None else sample.stamp

    def _command(self, cmd: GripperCommand) -> None:
        fault = self._fault()
        if fault is not None:
            raise DeviceError(f"gripper '{self.name}': command refused: {fault}")
        current = min(self.config.current_limit, cmd.max_force / self.config.force_per_amp)
        current = max(current, 0.1)
        if abs(current - self._current_limit) > 0.01 * self._current_limit:
            self._send(SetLimits(self.config.velocity_limit, current))
            self._current_limit = current
        self._send(SetInputPos(self.map.position(cmd.width)))
        with self._lock:
            if self._target_width is None or abs(self._target_width - cmd.width) > 1e-6:
                self._target_at = self.clock.now()
            self._target_width = cmd.width

    def _hold(self) -> None:
        with self._lock:
            pos = self._pos
            self._target_width = None if pos is None else min(max(self.map.width(pos), 0.0), self.max_width)
        if pos is not None and self._bus is not None:
            self._quiet_send(SetInputPos(pos))

    def _stop(self) -> None:
        self._hold()

    def estop(self) -> None:
        """CANSimple Estop: the ODrive disarms at once and latches ESTOP_REQUESTED until errors are cleared."""
        self._require_connected()
        self._send(Estop())

    def clear_errors(self) -> None:
        """Clear the axis errors and re-arm, holding the current position."""
        self._require_connected()
        self._send(ClearErrors())
        with self._lock:
            pos = self._pos
        if pos is not None:
            self._send(SetInputPos(pos))
        self._send(SetAxisState(AxisState.CLOSED_LOOP_CONTROL))

    def dropped(self) -> int:
        counts = self.errors.snapshot()
        return sum(counts.get(k, 0) for k in DROP_COUNTERS)

    # -- health -------------------------------------------------------------------------------------
    def _state(self) -> str:
        if not self.connected:
            return "closed"
        if self.clock.now() - self._last_bus_error < BUS_ERROR_HOLD_S:
            return "bus error"
        fault = self._fault()
        return "closed_loop" if fault is None else f"fault: {fault}"

    def _detail(self) -> dict[str, Any]:
        detail: dict[str, Any] = dict(self._meter.summary())
        with self._lock:
            hb = self._heartbeat
            detail.update(node_id=self.config.node_id, motor_position=self._pos, iq=self._iq,
                          axis_state=None if hb is None else hb.axis_state,
                          axis_error=None if hb is None else f"0x{hb.axis_error:08x}",
                          target_width=self._target_width, current_limit=self._current_limit,
                          dropped=self.dropped(), bus=f"{self.config.interface}:{self.config.channel}")
        return detail
