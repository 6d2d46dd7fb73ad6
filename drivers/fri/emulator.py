"""``FriControllerEmulator``: the robot controller's side of FRI, over real UDP (a virtual lab for one arm).

It sends a monitoring message to the client every send period, steps a joint model that tracks the commanded
positions (a first-order lag, as a stiff joint-impedance controller behaves), runs the session automaton
IDLE -> MONITORING_WAIT -> MONITORING_READY -> COMMANDING_WAIT -> COMMANDING_ACTIVE, derives the connection
quality from the share of replies that arrived within one send period, and keeps a log of every message sent
and answered. Faults are settable while it runs: packet loss (both ways), delay spikes, a forced quality, a
forced session state.

Checks on every reply (counted in the log): decodable, command identifier, client sequence +1, reflected
counter of a message actually sent, joint positions only in COMMANDING_ACTIVE (in COMMANDING_WAIT only the
echo of the ipo position), no position step faster than the joint velocity limits.

Run it alone: ``python -m dpaftg_ctrl.drivers.fri.emulator --client-port 30200 --period-ms 5``.
"""

from __future__ import annotations

import argparse
import array
import collections
import contextlib
import json
import math
import random
import select
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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

__all__ = ["EmulatorLog", "FriControllerEmulator", "main"]

# iiwa 7 R800 joint velocity limits (rad/s), as in the packaged URDF; used to check the client's steps
IIWA7_QD_MAX = np.array([1.71042267, 1.71042267, 1.74532925, 2.26892803, 2.44346095, 3.14159265, 3.14159265])
_QUALITY_WINDOW = 50


def _percentile(values: array.array, q: float) -> float | None:
    return float(np.percentile(np.frombuffer(values, dtype=np.float64), q)) if len(values) else None


@dataclass
class EmulatorLog:
    """What the controller saw. ``missed_replies``: delivered, non-IDLE messages not answered in one period."""

    sent: int = 0
    dropped_out: int = 0  # monitoring messages lost on purpose (packet loss)
    delayed_out: int = 0
    replies: int = 0
    dropped_in: int = 0  # replies lost on purpose
    replies_in_time: int = 0
    missed_replies: int = 0
    late_replies: int = 0
    decode_errors: int = 0
    wrong_id: int = 0
    sequence_errors: int = 0
    unknown_reflection: int = 0
    commands_outside_active: int = 0
    missing_commands: int = 0  # replies in COMMANDING_ACTIVE without joint positions
    velocity_violations: int = 0
    position_commands: int = 0
    overruns: int = 0  # cycles the emulator itself started late by more than a period
    latencies_s: array.array = field(default_factory=lambda: array.array("d"))
    state_changes: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k not in ("latencies_s", "state_changes")}
        lat = self.latencies_s
        out.update(latency_p50_s=_percentile(lat, 50), latency_p99_s=_percentile(lat, 99),
                   latency_max_s=max(lat) if len(lat) else None, state_changes=list(self.state_changes))
        return out


@dataclass
class _Pending:
    seq: int
    t_sent: float  # nominal (controller) send time: latency is measured from here, as the controller does
    state: SessionState
    ipo: np.ndarray


class FriControllerEmulator:
    def __init__(self, client_address: tuple[str, int], *, version: str = "1", send_period_ms: float = 5.0,
                 receive_multiplier: int = 1, bind: tuple[str, int] = ("127.0.0.1", 0),
                 initial_q: np.ndarray | None = None, stage_cycles: int = 10, time_constant_s: float = 0.01,
                 seed: int = 0) -> None:
        traits(version)  # validates
        if receive_multiplier < 1:
            raise ValueError("receive_multiplier must be >= 1")
        self.client_address = client_address
        self.version = version
        self.period_s = send_period_ms * 1e-3
        self.send_period_ms = send_period_ms
        self.receive_multiplier = receive_multiplier
        self.stage_cycles = stage_cycles
        self.time_constant_s = time_constant_s
        self.dof = 7
        self.q = np.zeros(self.dof) if initial_q is None else np.array(initial_q, dtype=np.float64)
        self.q_target = self.q.copy()
        self.log = EmulatorLog()
        # fault knobs
        self.packet_loss = 0.0
        self.reply_loss = 0.0
        self._delay_s = 0.0
        self._delay_until = -math.inf
        self._forced_quality: ConnectionQuality | None = None
        self.target_state = SessionState.COMMANDING_ACTIVE
        # session
        self.state = SessionState.IDLE
        self.quality = ConnectionQuality.POOR
        self._cycles_in_state = 0
        self._answered: collections.deque[bool] = collections.deque(maxlen=_QUALITY_WINDOW)
        self._pending: dict[int, _Pending] = {}
        self._seq = 0
        self._last_client_seq: int | None = None
        self._last_active_cmd: np.ndarray | None = None
        self._delayed: list[tuple[float, bytes]] = []
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._sock.setblocking(False)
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
                if now - next_t > self.period_s:
                    self.log.overruns += 1
                    next_t = now
                self._expire(next_t)
                self._step_model()
                self._advance_session()
                self._send_monitoring(next_t)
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
            _, datagram = self._delayed.pop(0)
            self._sendto(datagram)

    def _sendto(self, datagram: bytes) -> None:
        with contextlib.suppress(OSError):  # nobody listening yet (ICMP unreachable): the client sees nothing
            self._sock.sendto(datagram, self.client_address)

    def _drain_replies(self) -> None:
        while True:
            try:
                data, _ = self._sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP unreachable reported on the socket
                return
            t_rx = time.perf_counter()
            with self._lock:
                self._on_reply(data, t_rx)

    def _expire(self, now: float) -> None:
        """Messages whose send period passed without a reply are missed."""
        for seq in [s for s, p in self._pending.items() if now - p.t_sent > self.period_s * self.receive_multiplier]:
            p = self._pending.pop(seq)
            if p.state != SessionState.IDLE:
                self.log.missed_replies += 1
                self._answered.append(False)

    def _step_model(self) -> None:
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
            commanded_torque=tuple(tau), external_torque=(0.0,) * self.dof,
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

    def _send_monitoring(self, now: float) -> None:
        msg = self._monitoring_message(now)
        datagram = pack_datagram(encode_monitoring(msg, self.version, self.dof), self.version)
        self.log.sent += 1
        seq = self._seq
        self._seq += 1
        if self.packet_loss and self._rng.random() < self.packet_loss:
            self.log.dropped_out += 1
            if self.state != SessionState.IDLE:
                self._answered.append(False)  # the controller sees no reply either way
            return
        if self.state != SessionState.IDLE and seq % self.receive_multiplier == self.receive_multiplier - 1:
            self._pending[seq] = _Pending(seq, now, self.state, self.q_target.copy())
        if now < self._delay_until:
            self.log.delayed_out += 1
            self._delayed.append((now + self._delay_s, datagram))
            self._delayed.sort(key=lambda e: e[0])
        else:
            self._sendto(datagram)

    # -- replies --------------------------------------------------------------------------------------
    def _on_reply(self, data: bytes, t_rx: float) -> None:
        try:
            msg = decode_command(unpack_datagram(data, self.version), self.version, self.dof)
        except DecodeError:
            self.log.decode_errors += 1
            return
        if msg.header.message_identifier != COMMAND_MESSAGE_ID:
            self.log.wrong_id += 1
            return
        seq = msg.header.sequence_counter
        if self._last_client_seq is not None and seq != (self._last_client_seq + 1) & 0xFFFFFFFF:
            self.log.sequence_errors += 1
        self._last_client_seq = seq
        if self.reply_loss and self._rng.random() < self.reply_loss:  # lost after the client's counter check
            self.log.dropped_in += 1
            return
        self.log.replies += 1
        pending = self._pending.pop(msg.header.reflected_sequence_counter, None)
        if pending is None:
            self.log.unknown_reflection += 1  # or late: its period had already expired
            self.log.late_replies += 1
            return
        latency = t_rx - pending.t_sent
        self.log.latencies_s.append(latency)
        self.log.replies_in_time += 1
        self._answered.append(True)
        q_cmd = None if msg.command_data is None else msg.command_data.joint_position
        if pending.state == SessionState.COMMANDING_ACTIVE:
            if q_cmd is None:
                self.log.missing_commands += 1
                return
            self._accept_command(np.asarray(q_cmd))
        elif q_cmd is not None and (pending.state != SessionState.COMMANDING_WAIT
                                    or not np.allclose(q_cmd, pending.ipo, atol=1e-9, rtol=0)):
            self.log.commands_outside_active += 1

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


# -- command line ---------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dpaftg_ctrl.drivers.fri.emulator",
                                description="Emulate a KUKA Sunrise controller's FRI side for one arm.")
    p.add_argument("--client-host", default="127.0.0.1", help="where the FRI client listens")
    p.add_argument("--client-port", type=int, default=30200)
    p.add_argument("--bind-host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0, help="local UDP port of the emulator (0: any)")
    p.add_argument("--version", choices=["1", "2.5", "2.7"], default="1")
    p.add_argument("--period-ms", type=float, default=5.0)
    p.add_argument("--receive-multiplier", type=int, default=1)
    p.add_argument("--stage-cycles", type=int, default=10)
    p.add_argument("--loss", type=float, default=0.0, help="probability of dropping each datagram, both ways")
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run (0: until interrupted)")
    p.add_argument("--json", default=None, help="write the log summary here at the end")
    args = p.parse_args(argv)
    emu = FriControllerEmulator((args.client_host, args.client_port), version=args.version,
                                send_period_ms=args.period_ms, receive_multiplier=args.receive_multiplier,
                                bind=(args.bind_host, args.port), stage_cycles=args.stage_cycles)
    emu.packet_loss = emu.reply_loss = args.loss
    print(f"FRI {args.version} emulator on {emu.address[0]}:{emu.address[1]} -> client "
          f"{args.client_host}:{args.client_port}, {args.period_ms} ms", flush=True)
    try:
        with emu:
            deadline = time.monotonic() + args.duration if args.duration > 0 else math.inf
            while time.monotonic() < deadline:
                time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    summary = emu.log.summary()
    summary.update(state=emu.state.name, quality=emu.quality.name, period_ms=args.period_ms, version=args.version)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)
    print(json.dumps({k: v for k, v in summary.items() if k != "state_changes"}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
