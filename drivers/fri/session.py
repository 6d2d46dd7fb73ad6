"""The client side of an FRI session, free of sockets: state machine, command integrator, watchdog.

:class:`FriSession` turns each decoded monitoring message into the reply the client sends (or ``None``), as the
SDK's ``ClientApplication::step`` does: no reply in IDLE; one reply per ``receiveMultiplier`` monitoring
messages otherwise, with the client's own ``sequenceCounter`` (from 0, +1 per reply) and the monitoring
message's counter reflected. Joint positions leave the client only in COMMANDING_ACTIVE (the integrated
policy command) and in COMMANDING_WAIT, where the SDK's ``waitForCommand`` echoes the controller's own ipo
position back (a hold, never a motion). Every state change re-seeds the integrator from the ipo position
(commanding states) or the measured position (others).

:class:`CommandIntegrator` integrates the 60 Hz joint-velocity command into positions at the FRI rate with
velocity, acceleration and position limits, and ramps the velocity to zero at ``stop_deceleration`` when the
newest command is older than the watchdog timeout, on ``stop()``, or while the session must hold (poor
connection quality).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dpaftg_ctrl.drivers.fri.messages import (
    COMMAND_MESSAGE_ID,
    MONITORING_MESSAGE_ID,
    CommandData,
    CommandMessage,
    ConnectionQuality,
    DecodeError,
    MessageHeader,
    MonitoringMessage,
    SessionState,
)
from dpaftg_ctrl.types import SafetyEvent, SafetyEventKind, Severity

__all__ = ["MAX_REPLY_PERIOD_S", "CommandIntegrator", "FriSession", "IntegratorLimits", "WrongMessageId"]

MAX_REPLY_PERIOD_S = 0.1  # send period x receive multiplier: the longest step the integrator takes at once

_COMMANDING = (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE)


class WrongMessageId(DecodeError):
    """A well-formed message whose identifier is not the monitoring message's."""


@dataclass(frozen=True)
class IntegratorLimits:
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    qdd_max: float  # rad/s^2, while tracking the policy command
    stop_deceleration: float  # rad/s^2, for watchdog, stop() and hold ramps


class CommandIntegrator:
    """Joint-velocity command -> joint-position command, at the FRI rate. Thread-safe."""

    def __init__(self, limits: IntegratorLimits, watchdog_timeout_s: float) -> None:
        self.limits = limits
        self.watchdog_timeout_s = float(watchdog_timeout_s)
        self._lock = threading.Lock()
        dof = limits.qd_max.shape[0]
        self._q = np.full(dof, np.nan)
        self._qd = np.zeros(dof)
        self._target = np.zeros(dof)
        self._stamp: float | None = None
        self._stopping = False
        self._zeros = np.zeros(dof)
        self._neg_qd_max = -limits.qd_max
        self.hold = False  # set by the session while it must not move (poor quality)

    @property
    def seeded(self) -> bool:
        with self._lock:
            return bool(np.all(np.isfinite(self._q)))

    @property
    def position(self) -> np.ndarray:
        with self._lock:
            return self._q.copy()

    @property
    def velocity(self) -> np.ndarray:
        with self._lock:
            return self._qd.copy()

    def reseed(self, q: np.ndarray) -> None:
        """Restart from ``q`` at rest; the policy command must be given again (it counts as stale)."""
        with self._lock:
            self._q = np.clip(np.asarray(q, dtype=np.float64), self.limits.q_min, self.limits.q_max)
            self._qd = np.zeros_like(self._q)
            self._stamp = None

    def set_velocity(self, qd: np.ndarray, stamp: float) -> None:
        with self._lock:
            self._target = np.clip(np.asarray(qd, dtype=np.float64), -self.limits.qd_max, self.limits.qd_max)
            self._stamp = float(stamp)
            self._stopping = False

    def stop(self) -> None:
        with self._lock:
            self._stopping = True

    def watchdog_expired(self, now: float) -> bool:
        with self._lock:
            return self._expired(now)

    def _expired(self, now: float) -> bool:
        return self._stamp is None or now - self._stamp > self.watchdog_timeout_s

    def step(self, dt: float, now: float) -> np.ndarray:
        """Advance by ``dt`` seconds; returns the new position command (a copy).

        Bounds with ``np.minimum`` / ``np.maximum`` (ufuncs: a fraction of ``np.clip``'s call overhead; the same
        result, since every lower bound here is <= its upper bound): this runs once per FRI datagram.
        """
        lim = self.limits
        mn, mx = np.minimum, np.maximum
        with self._lock:
            if not np.isfinite(self._q).all():
                raise RuntimeError("CommandIntegrator.step before reseed")
            if self._stopping or self.hold or self._expired(now):
                target, accel = self._zeros, lim.stop_deceleration
            else:
                target, accel = self._target, lim.qdd_max
            dv = accel * dt
            qd = self._qd + mn(mx(target - self._qd, -dv), dv)
            qd = mn(mx(qd, self._neg_qd_max), lim.qd_max)
            # brake before a position limit at the stop deceleration (discrete bound sqrt(2 a (d - a dt^2 / 8))),
            # and never step past it: the safety filter brakes earlier, this is the last guard
            a = lim.stop_deceleration
            margin = a * dt * dt / 8
            q = self._q
            up = np.sqrt(2 * a * mx(0.0, lim.q_max - q - margin))
            down = np.sqrt(2 * a * mx(0.0, q - lim.q_min - margin))
            qd = mn(mx(qd, -down), up)
            qd = mn(mx(qd, (lim.q_min - q) / dt), (lim.q_max - q) / dt)
            self._q = q + qd * dt
            self._qd = qd
            return self._q.copy()


EventSink = Callable[[SafetyEvent], None]


class FriSession:
    """Decides each reply. ``handle`` is called by the receive thread for every decoded monitoring message."""

    def __init__(self, integrator: CommandIntegrator, dof: int, default_period_s: float, source: str, *,
                 on_event: EventSink | None = None,
                 min_quality: ConnectionQuality = ConnectionQuality.FAIR) -> None:
        self.integrator = integrator
        self.dof = dof
        self.default_period_s = float(default_period_s)
        self.source = source
        self.on_event = on_event
        self.min_quality = min_quality
        self.state: SessionState | None = None
        self.quality: ConnectionQuality | None = None
        self.tracking_performance: float | None = None
        self.sequence_counter = 0
        self._last_send_counter = 0
        self._watchdog_tripped = False
        self.replies_sent = 0
        self.position_commands_sent = 0

    # -- events ---------------------------------------------------------------------------------------
    def _emit(self, now: float, kind: SafetyEventKind, severity: Severity, message: str, **data) -> None:
        if self.on_event is not None:
            self.on_event(SafetyEvent(now, kind, severity, self.source, message, data))

    def reset(self) -> None:
        """Forget the session (connection lost): the next message is treated as a state change."""
        self.state = None
        self._last_send_counter = 0

    # -- the step -------------------------------------------------------------------------------------
    def handle(self, msg: MonitoringMessage, now: float) -> CommandMessage | None:
        if msg.header.message_identifier != MONITORING_MESSAGE_ID:
            raise WrongMessageId(f"message identifier {msg.header.message_identifier:#x}, expected "
                                 f"{MONITORING_MESSAGE_ID:#x}")
        info = msg.connection_info
        # a message without connectionInfo decodes to the defaults (IDLE, POOR), as nanopb does
        state = info.session_state if info is not None else SessionState.IDLE
        quality = info.quality if info is not None else ConnectionQuality.POOR
        measured = msg.monitor_data.measured_joint_position if msg.monitor_data is not None else None
        ipo = msg.ipo_data.joint_position if msg.ipo_data is not None else None
        if state != SessionState.IDLE and measured is None:
            raise DecodeError(f"monitoring message in {state.name} without measuredJointPosition")
        if info is not None:  # checked before anything changes: a refused message leaves the session as it was
            reply_period = ((info.send_period_ms * 1e-3 if info.send_period_ms else self.default_period_s)
                            * max(1, info.receive_multiplier or 1))
            if reply_period > MAX_REPLY_PERIOD_S:  # one integrator step would move the arm this far
                raise DecodeError(f"reply period {reply_period * 1e3:g} ms (send period x receive multiplier) "
                                  f"beyond {MAX_REPLY_PERIOD_S * 1e3:g} ms")
        if msg.ipo_data is not None and msg.ipo_data.tracking_performance is not None:
            self.tracking_performance = msg.ipo_data.tracking_performance
        self._on_quality(quality, state, now)
        if state != self.state:
            self._on_state_change(self.state, state, measured, ipo, now)

        if state == SessionState.IDLE:
            return None  # the SDK sends nothing back in IDLE
        self._last_send_counter += 1
        multiplier = max(1, info.receive_multiplier or 1) if info is not None else 1
        if self._last_send_counter < multiplier:
            return None
        self._last_send_counter = 0

        data: CommandData | None = None
        if state == SessionState.COMMANDING_WAIT:
            hold = ipo if ipo is not None else measured
            self.integrator.reseed(np.asarray(hold))
            data = CommandData(joint_position=tuple(hold))  # type: ignore[arg-type]
        elif state == SessionState.COMMANDING_ACTIVE:
            period_s = (info.send_period_ms * 1e-3 if info is not None and info.send_period_ms
                        else self.default_period_s)
            q = self.integrator.step(period_s * multiplier, now)
            self._check_watchdog(now)
            data = CommandData(joint_position=tuple(q.tolist()))
            self.position_commands_sent += 1
        reply = CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, self.sequence_counter & 0xFFFFFFFF,
                                             msg.header.sequence_counter), data)
        self.sequence_counter += 1
        self.replies_sent += 1
        return reply

    def _on_state_change(self, old: SessionState | None, new: SessionState, measured, ipo, now: float) -> None:
        seed = ipo if new in _COMMANDING and ipo is not None else measured
        if seed is not None:
            self.integrator.reseed(np.asarray(seed))
        self._watchdog_tripped = False
        self.state = new
        if old == SessionState.COMMANDING_ACTIVE:
            self._emit(now, SafetyEventKind.DEVICE_FAULT, Severity.STOP,
                       f"FRI session left COMMANDING_ACTIVE for {new.name}: commands stopped",
                       old=old.name, new=new.name)
        elif new == SessionState.COMMANDING_ACTIVE:
            self._emit(now, SafetyEventKind.DEVICE_FAULT, Severity.INFO, "FRI session COMMANDING_ACTIVE",
                       old=None if old is None else old.name, new=new.name)

    def _on_quality(self, quality: ConnectionQuality, state: SessionState, now: float) -> None:
        poor = quality < self.min_quality
        # outside command mode a poor quality moves nothing; a drop that ends command mode is still reported
        commanding = self.state in _COMMANDING or state in _COMMANDING
        if poor and not self.integrator.hold and commanding:
            self._emit(now, SafetyEventKind.DEVICE_FAULT, Severity.WARNING,
                       f"FRI connection quality {quality.name}: ramping the velocity to zero",
                       quality=quality.name)
        elif not poor and self.integrator.hold and commanding:
            self._emit(now, SafetyEventKind.DEVICE_FAULT, Severity.INFO,
                       f"FRI connection quality back to {quality.name}", quality=quality.name)
        self.integrator.hold = poor
        self.quality = quality

    def _check_watchdog(self, now: float) -> None:
        expired = self.integrator.watchdog_expired(now)
        if expired and not self._watchdog_tripped and np.any(self.integrator.velocity != 0):
            self._watchdog_tripped = True
            self._emit(now, SafetyEventKind.OVERRUN, Severity.WARNING,
                       "no fresh joint-velocity command within the watchdog timeout: ramping to zero",
                       timeout_s=self.integrator.watchdog_timeout_s)
        elif not expired:
            self._watchdog_tripped = False
