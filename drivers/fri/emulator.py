"""``FriControllerEmulator``: the robot controller's side of FRI, over real UDP (a virtual lab for one arm).

It sends a monitoring message to the client every send period, steps a joint model that tracks the commanded
positions (a first-order lag, as a stiff joint-impedance controller behaves), runs the session automaton
IDLE -> MONITORING_WAIT -> MONITORING_READY -> COMMANDING_WAIT -> COMMANDING_ACTIVE, derives the connection
quality from the share of replies that arrived within one send period, and keeps a log of every message sent
and answered. Faults are settable while it runs: packet loss (both ways), delay spikes, a forced quality, a
forced session state. ``hand_guide(motion)`` stands for a person moving the arm in the controller's own
hand-guiding mode: outside command mode the measured joints follow ``motion(t)`` and the external torques
show the push (the session held at MONITORING_READY, as a Sunrise application that opens FRI for
monitoring only).

Checks on every reply (counted in the log): decodable, command identifier, client sequence +1, reflected
counter of a message actually sent, joint positions only in COMMANDING_ACTIVE (in COMMANDING_WAIT only the
echo of the ipo position), no position step faster than the joint velocity limits.

Run it alone: ``python -m dpaftg_ctrl.drivers.fri.emulator_cli --client-port 30200 --period-ms 5``.
"""

from __future__ import annotations

import collections
import contextlib
import math
import random
import select
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from dpaftg_ctrl.drivers.fri.emulator_log import _DELAYED, _DROPPED, _SENT, OUTCOMES, EmulatorLog
from dpaftg_ctrl.drivers.fri.framing import pack_datagram, unpack_datagram
from dpaftg_ctrl.drivers.fri.messages import (
    COMMAND_MESSAGE_ID,
    MONITORING_MESSAGE_ID,
    ClientCommandMode,
    ConnectionInfo,
    ConnectionQuality,
    ControlMode,
    DecodeError,
    DriveState,
    IpoData,
    MessageHeader,
    MonitorData,
    MonitoringMessage,
    OperationMode,
    OverlayType,
    RobotInfo,
    SafetyState,
    SessionState,
    decode_command,
    encode_monitoring,
    traits,
)
from dpaftg_ctrl.drivers.fri.netstamp import ANCILLARY_SPACE, enable_kernel_timestamps, kernel_rx_time

__all__ = ["OUTCOMES", "EmulatorLog", "FriControllerEmulator"]

# iiwa 7 R800 joint velocity limits (rad/s), as in the packaged URDF; used to check the client's steps
IIWA7_QD_MAX = np.array([1.71042267, 1.71042267, 1.74532925, 2.26892803, 2.44346095, 3.14159265, 3.14159265])
_QUALITY_WINDOW = 50


class FriControllerEmulator:
    def __init__(self, client_address: tuple[str, int], *, version: str = "1", send_period_ms: float = 5.0,
                 receive_multiplier: int = 1, bind: tuple[str, int] = ("127.0.0.1", 0),
                 initial_q: np.ndarray | None = None, stage_cycles: int = 10, time_constant_s: float = 0.01,
                 seed: int = 0, catch_up_s: float = 0.0) -> None:
        """``catch_up_s``: 0 (the default) starts a cycle late by more than a period afresh (an overrun: the
        cycles in between are never sent); above 0, cycles up to that late are still sent, each with its own
        controller time stamp and joint state, as a controller with a real-time clock would have sent them
        (``log.caught_up``; a stall longer than that is an overrun). The live quality judges each reply from
        the message's actual send, so the emulator's own lateness is not the client's."""
        traits(version)  # validates
        if receive_multiplier < 1:
            raise ValueError("receive_multiplier must be >= 1")
        self.client_address = client_address
        self.version = version
        self.period_s = send_period_ms * 1e-3
        self.send_period_ms = send_period_ms
        self.receive_multiplier = receive_multiplier
        self.catch_up_s = float(catch_up_s)
        self.stage_cycles = stage_cycles
        self.time_constant_s = time_constant_s
        self.dof = 7
        self.q = np.zeros(self.dof) if initial_q is None else np.array(initial_q, dtype=np.float64)
        self.q_target = self.q.copy()
        self.log = EmulatorLog(period_s=self.period_s, receive_multiplier=receive_multiplier)
        # fault knobs
        self.packet_loss = 0.0
        self.reply_loss = 0.0
        self._delay_s = 0.0
        self._delay_until = -math.inf
        self._forced_quality: ConnectionQuality | None = None
        self.target_state = SessionState.COMMANDING_ACTIVE
        self._guide: Callable[[float], np.ndarray] | None = None  # hand-guiding: t (s) -> measured joints
        self._guide_t0 = 0.0
        self._external_tau = np.zeros(self.dof)
        # session
        self.state = SessionState.IDLE
        self.quality = ConnectionQuality.POOR
        self._cycles_in_state = 0
        self._answered: collections.deque[bool] = collections.deque(maxlen=_QUALITY_WINDOW)
        self._pending: dict[int, float] = {}  # seq -> nominal send time (wall) of live-due messages
        self._seq = 0
        self._delivered_k = 0  # delivered non-IDLE messages so far (the client's receive-multiplier count)
        self._anchor_k: int | None = None
        self._last_client_seq: int | None = None
        self._last_active_cmd: np.ndarray | None = None
        self._delayed: list[tuple[float, int, bytes]] = []  # (release time, seq, datagram)
        self._delayed_nominal: dict[int, float] = {}
        self._sent_info: collections.OrderedDict[int, tuple[SessionState, np.ndarray]] = collections.OrderedDict()
        self._rng = random.Random(seed)
        self._lock = threading.RLock()  # the cycle holds it while it drains replies
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._sock.setblocking(False)
        self.kernel_timestamps = enable_kernel_timestamps(self._sock)
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.perf_counter()

    # -- control --------------------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    def start(self) -> FriControllerEmulator:
        if self._thread is None:
            self._running.set()
            self._thread = threading.Thread(target=self._run, name="fri-emulator", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._lock:
            if self.log.t_stop is None:
                with contextlib.suppress(OSError):
                    self._drain_replies()  # what arrived before the stop still counts
                self.log.t_stop = time.time()
        self._sock.close()

    def __enter__(self) -> FriControllerEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def delay_spike(self, delay_s: float, duration_s: float) -> None:
        """Hold every outgoing monitoring message ``delay_s`` for the next ``duration_s`` seconds."""
        with self._lock:
            self._delay_s = float(delay_s)
            self._delay_until = time.perf_counter() + float(duration_s)

    def set_quality(self, quality: ConnectionQuality | None) -> None:
        """Force the reported quality (None: derive it from the replies again)."""
        with self._lock:
            self._forced_quality = quality

    def set_session_state(self, state: SessionState) -> None:
        """Jump to ``state`` and stay there (as when the Sunrise application ends or pauses its FRI motion)."""
        with self._lock:
            self.target_state = state
            self._change_state(state, "forced")

    def release_session(self) -> None:
        """Let the automaton climb to COMMANDING_ACTIVE again."""
        with self._lock:
            self.target_state = SessionState.COMMANDING_ACTIVE

    def hand_guide(self, motion: Callable[[float], np.ndarray] | None) -> None:
        """A person guides the arm: outside command mode the joints follow ``motion(t)`` (t in s from now) and
        the session stays at MONITORING_READY (FRI opened for monitoring only). None: the arm holds again."""
        with self._lock:
            self._guide = motion
            self._guide_t0 = time.perf_counter()
            if motion is not None:
                self.target_state = SessionState.MONITORING_READY
                self._change_state(min(self.state, SessionState.MONITORING_READY), "hand guiding")

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"state": self.state.name, "quality": self.quality.name, "q": self.q.tolist(),
                    "q_target": self.q_target.tolist(), **self.log.summary()}

    # -- the controller cycle -------------------------------------------------------------------------
    def _run(self) -> None:
        next_t = time.perf_counter()
        while self._running.is_set():
            self._wait_until(next_t)
            now = time.perf_counter()
            with self._lock:
                late = now - next_t > self.period_s
                if late and now - next_t <= self.catch_up_s:
                    self.log.caught_up += 1  # sent now, stamped and moved as of its own cycle
                elif late:
                    self.log.overruns += 1
                    next_t = now
                self._drain_replies()  # replies the kernel holds were received before this cycle: judge them first
                self._expire(time.time())
                self._step_model(next_t)
                self._advance_session()
                self._send_monitoring(next_t, sent=now if late else None)
            next_t += self.period_s

    def _wait_until(self, deadline: float) -> None:
        while True:
            now = time.perf_counter()
            wake = deadline
            if self._delayed:
                wake = min(wake, self._delayed[0][0])
            timeout = wake - now
            if timeout <= 0 and wake == deadline:
                self._flush_delayed(now)
                return
            readable, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
            if readable:
                self._drain_replies()
            self._flush_delayed(time.perf_counter())

    def _flush_delayed(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now:
            _, seq, datagram = self._delayed.pop(0)
            with self._lock:
                self._sendto(seq, datagram, self._delayed_nominal.pop(seq, time.perf_counter()))

    def _sendto(self, seq: int, datagram: bytes, nominal: float) -> None:
        log = self.log
        log.flags[seq] |= _SENT
        log.send_lateness[seq] = max(0.0, time.perf_counter() - nominal)
        log.t_tx[seq] = time.time()
        with contextlib.suppress(OSError):  # nobody listening yet (ICMP unreachable): the client sees nothing
            self._sock.sendto(datagram, self.client_address)

    def _drain_replies(self) -> None:
        """Read every reply waiting on the socket, each with the kernel's receive stamp."""
        space = ANCILLARY_SPACE
        while True:
            try:
                data, anc, _, _ = self._sock.recvmsg(4096, space)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP unreachable reported on the socket
                return
            t_rx = kernel_rx_time(anc)
            if t_rx is None:
                t_rx = time.time()
            with self._lock:
                self._on_reply(data, t_rx)

    def _expire(self, now: float) -> None:
        """Live quality: due messages whose reply window (from the nominal cycle) passed unanswered."""
        window = self.period_s * self.receive_multiplier
        for seq in [s for s, t in self._pending.items() if now - t > window]:
            self._pending.pop(seq)
            self._answered.append(False)

    def _step_model(self, cycle_t: float | None = None) -> None:
        if self._guide is not None and self.state != SessionState.COMMANDING_ACTIVE:
            t = time.perf_counter() if cycle_t is None or not self.catch_up_s else cycle_t
            q = np.asarray(self._guide(max(0.0, t - self._guide_t0)), dtype=np.float64)
            self._external_tau = 20.0 * (q - self.q) / self.period_s  # the push that moves a damped arm, N m
            self.q = q
            self.q_target = q.copy()
            return
        self._external_tau = np.zeros(self.dof)
        alpha = 1.0 - math.exp(-self.period_s / self.time_constant_s)
        self.q = self.q + alpha * (self.q_target - self.q)
        if self.state != SessionState.COMMANDING_ACTIVE:
            self.q_target = self.q.copy()  # the Sunrise motion holds where the robot is

    def _quality_from_replies(self) -> ConnectionQuality:
        if self._forced_quality is not None:
            return self._forced_quality
        n = len(self._answered)
        if n < min(self.stage_cycles, _QUALITY_WINDOW):
            return ConnectionQuality.POOR
        share = sum(self._answered) / n
        if share >= 0.99:
            return ConnectionQuality.EXCELLENT
        if share >= 0.95:
            return ConnectionQuality.GOOD
        if share >= 0.8:
            return ConnectionQuality.FAIR
        return ConnectionQuality.POOR

    def _change_state(self, state: SessionState, why: str) -> None:
        if state == self.state:
            return
        self.log.state_changes.append({"t": time.perf_counter() - self._t0, "from": self.state.name,
                                       "to": state.name, "why": why})
        self.state = state
        self._cycles_in_state = 0
        self._last_active_cmd = None
        self.q_target = self.q.copy()

    def _advance_session(self) -> None:
        self.quality = self._quality_from_replies()
        self._cycles_in_state += 1
        s, target, good = self.state, self.target_state, self.quality >= ConnectionQuality.GOOD
        if s >= SessionState.MONITORING_READY and self.quality == ConnectionQuality.POOR:
            self._change_state(SessionState.MONITORING_WAIT, "quality POOR")
        elif s > target:
            self._change_state(target, "target")
        elif s == target or self._cycles_in_state < self.stage_cycles:
            return
        elif s == SessionState.IDLE:
            self._change_state(SessionState.MONITORING_WAIT, "session opened")
        elif s == SessionState.MONITORING_WAIT and good:
            self._change_state(SessionState.MONITORING_READY, "quality good")
        elif s == SessionState.MONITORING_READY:
            self._change_state(SessionState.COMMANDING_WAIT, "command mode requested")
        elif s == SessionState.COMMANDING_WAIT and good:
            self._change_state(SessionState.COMMANDING_ACTIVE, "client synchronised")

    def _monitoring_message(self, now: float) -> MonitoringMessage:
        t = now - self._t0 + 1_000_000.0
        sec = int(t)
        ipo = self.q_target
        tau = 1000.0 * (self.q_target - self.q)  # a stiff joint spring's torque, N m
        commanding = self.state in (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE)
        err = float(np.max(np.abs(self.q_target - self.q)))
        monitor = MonitorData(
            measured_joint_position=tuple(self.q), measured_torque=tuple(tau),
            commanded_joint_position=tuple(ipo) if traits(self.version).commanded_joint_position else None,
            commanded_torque=tuple(tau), external_torque=tuple(self._external_tau),
            timestamp=(sec, int((t - sec) * 1e9)))
        return MonitoringMessage(
            header=MessageHeader(MONITORING_MESSAGE_ID, self._seq & 0xFFFFFFFF, 0),
            robot_info=RobotInfo(self.dof, SafetyState.NORMAL_OPERATION, (DriveState.ACTIVE,) * self.dof,
                                 OperationMode.AUTOMATIC_MODE, ControlMode.JOINT_IMPEDANCE_CONTROLMODE),
            monitor_data=monitor,
            connection_info=ConnectionInfo(self.state, self.quality, max(1, round(self.send_period_ms)),
                                           self.receive_multiplier),
            ipo_data=IpoData(tuple(ipo), ClientCommandMode.JOINT_POSITION, OverlayType.JOINT,
                             max(0.0, 1.0 - err / 0.05) if commanding else 0.0) if commanding else
            IpoData(tuple(ipo), None, None, None))

    def _send_monitoring(self, now: float, sent: float | None = None) -> None:
        """The cycle at ``now`` (its nominal time); ``sent``: when a caught-up cycle actually goes out."""
        msg = self._monitoring_message(now)
        if sent is not None:
            now = sent  # judged, delayed and logged from its actual send
        datagram = pack_datagram(encode_monitoring(msg, self.version, self.dof), self.version)
        log = self.log
        log.sent += 1
        seq = self._seq
        self._seq += 1
        idle = self.state == SessionState.IDLE
        for name, value in (("t_tx", math.nan), ("send_lateness", math.nan), ("state", int(self.state)),
                            ("flags", 0), ("k", -1), ("t_rx", math.nan)):
            getattr(log, name).append(value)
        if self.packet_loss and self._rng.random() < self.packet_loss:
            log.dropped_out += 1
            log.flags[seq] |= _DROPPED
            if not idle:
                self._answered.append(False)  # the controller sees no reply either way
            return
        self._sent_info[seq] = (self.state, self.q_target.copy())
        if len(self._sent_info) > 4096:
            self._sent_info.popitem(last=False)
        if not idle:
            k = log.k[seq] = self._delivered_k
            self._delivered_k += 1
            rm = self.receive_multiplier
            # live due-ness: every message with a multiplier of 1, else the client's phase once it is known
            if rm == 1 or (self._anchor_k is not None and (k - self._anchor_k) % rm == 0):
                # the nominal cycle time on the wall clock: the live quality judges from it, as the controller
                self._pending[seq] = time.time() - max(0.0, time.perf_counter() - now)
        if now < self._delay_until:
            log.delayed_out += 1
            log.flags[seq] |= _DELAYED
            self._delayed_nominal[seq] = now
            self._delayed.append((now + self._delay_s, seq, datagram))
            self._delayed.sort(key=lambda e: e[0])
        else:
            self._sendto(seq, datagram, now)

    # -- replies --------------------------------------------------------------------------------------
    def _on_reply(self, data: bytes, t_rx: float) -> None:
        """One reply; ``t_rx`` is its kernel receive time (wall clock)."""
        log = self.log
        try:
            msg = decode_command(unpack_datagram(data, self.version), self.version, self.dof)
        except DecodeError:
            log.decode_errors += 1
            return
        if msg.header.message_identifier != COMMAND_MESSAGE_ID:
            log.wrong_id += 1
            return
        seq = msg.header.sequence_counter
        if self._last_client_seq is not None and seq != (self._last_client_seq + 1) & 0xFFFFFFFF:
            log.sequence_errors += 1
        self._last_client_seq = seq
        if self.reply_loss and self._rng.random() < self.reply_loss:  # lost after the client's counter check
            log.dropped_in += 1
            return
        log.replies += 1
        reflected = msg.header.reflected_sequence_counter
        if not 0 <= reflected < len(log.t_rx) or not log.flags[reflected] & _SENT:
            log.unknown_reflection += 1
            return
        if not math.isnan(log.t_rx[reflected]):
            log.duplicate_replies += 1
            return
        log.t_rx[reflected] = t_rx
        window = self._answered
        if self._anchor_k is None or (len(window) == window.maxlen and not any(window)):
            window.clear()  # a client's first reply, or its return after a silent window: judge it from here
        k = log.k[reflected]
        if k >= 0 and (self._anchor_k is None or (k - self._anchor_k) % self.receive_multiplier):
            if self._anchor_k is not None:
                log.phase_resyncs += 1
            self._anchor_k = k
            log.anchors.append((reflected, k))
        q_cmd = None if msg.command_data is None else msg.command_data.joint_position
        state, ipo = self._sent_info.get(reflected, (SessionState(log.state[reflected]), None))
        if state == SessionState.COMMANDING_ACTIVE:
            if q_cmd is None:
                log.missing_commands += 1
        elif q_cmd is not None and (state != SessionState.COMMANDING_WAIT or ipo is None
                                    or not np.allclose(q_cmd, ipo, atol=1e-9, rtol=0)):
            log.commands_outside_active += 1  # checked on every reply, in time or late
        nominal = self._pending.pop(reflected, None)
        in_time = nominal is not None and t_rx - nominal <= self.period_s * self.receive_multiplier
        if nominal is not None:
            self._answered.append(in_time)
        if not in_time:  # its window had passed (live view): the controller ignores it, as late
            log.live_late += 1
            return
        if state == SessionState.COMMANDING_ACTIVE and q_cmd is not None:
            self._accept_command(np.asarray(q_cmd))

    def _accept_command(self, q_cmd: np.ndarray) -> None:
        if self.state != SessionState.COMMANDING_ACTIVE:
            return  # answered an ACTIVE message after the session had left it: the controller ignores it
        dt = self.period_s * self.receive_multiplier
        reference = self._last_active_cmd if self._last_active_cmd is not None else self.q_target
        if np.any(np.abs(q_cmd - reference) > IIWA7_QD_MAX * dt * 1.01 + 1e-12):
            self.log.velocity_violations += 1
        self._last_active_cmd = q_cmd
        self.q_target = q_cmd.copy()
        self.log.position_commands += 1
