"""``KukaFriRobot``: an FRI client for one LBR iiwa behind the Robot interface (type ``kuka_fri``).

One UDP socket per arm, bound to the configured port (30200 / 30201 by default). The socket belongs to a reply
loop (:mod:`~dpaftg_ctrl.drivers.fri.reply_loop`) that answers every monitoring datagram at once and runs the
session, the command integrator and its watchdog: by default in a process of its own (``reply_loop:
process``: its own interpreter and GIL, SCHED_FIFO where permitted), else in a thread of this process
(``reply_loop: thread``). Either way this object only exchanges data with it through a shared-memory
:class:`~dpaftg_ctrl.drivers.fri.channel.Channel`: ``command_velocity`` writes the newest joint-velocity target
and its stamp, ``read`` / ``health`` / ``drain_events`` read the newest state, counters and events, and
``drain`` every measured state since the capture started (the channel's sample ring: the device contract's
sample queue, kept where the samples arrive; samples overwritten before a drain count as
``capture_overflow``). Nothing a datagram contains can raise out of the loop: every fault is counted by name in
``health().errors``. Only the configured ``controller_host`` is answered (a datagram from any other sender is
dropped and counted as ``foreign_sender``), and the port is never shared with another socket (no ``SO_REUSEADDR``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import socket
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from dpaftg_ctrl.devices import DeviceContext, DeviceError, ErrorCounters, Robot
from dpaftg_ctrl.drivers.fri import channel as ch_mod
from dpaftg_ctrl.drivers.fri.channel import ERROR_COUNTERS, STAT_COUNTERS, Channel
from dpaftg_ctrl.drivers.fri.config import KukaFriConfig
from dpaftg_ctrl.drivers.fri.messages import ConnectionQuality, SessionState
from dpaftg_ctrl.drivers.fri.reply_loop import ReplyLoop, ReplyLoopSpec, spec_to_json
from dpaftg_ctrl.drivers.fri.session import IntegratorLimits
from dpaftg_ctrl.types import JointState, SafetyEvent, SafetyEventKind, Severity

__all__ = ["KukaFriRobot"]

log = logging.getLogger(__name__)

START_TIMEOUT_S = 15.0  # a fresh interpreter importing numpy takes ~0.2 s; much more on a loaded machine
_STOP_TIMEOUT_S = 2.0


class _ChannelCounters(ErrorCounters):
    """The driver's error counters: those of the running reply loop plus those of earlier connections."""

    def __init__(self, robot: KukaFriRobot) -> None:
        super().__init__(*ERROR_COUNTERS)
        self._robot = robot

    def inc(self, name: str, n: int = 1) -> None:  # this side counts nothing the loop counts
        super().inc(name, n)

    def snapshot(self) -> dict[str, int]:
        out = super().snapshot()
        ch = self._robot._channel
        if ch is not None:
            for name, value in ch.counter_snapshot(ERROR_COUNTERS).items():
                out[name] = out.get(name, 0) + value
        return out

    def __getitem__(self, name: str) -> int:
        return self.snapshot().get(name, 0)

    def absorb(self, ch: Channel) -> None:
        """Keep a closing channel's counts."""
        for name, value in ch.counter_snapshot(ERROR_COUNTERS).items():
            super().inc(name, value)


class KukaFriRobot(Robot):
    def __init__(self, config: KukaFriConfig, context: DeviceContext) -> None:

        if config.controller_host is None:
            raise DeviceError(f"{config.name}: a KUKA FRI robot needs its controller_host (the KONI address of "
                              f"its controller): datagrams from any other sender are dropped")
        model = config.robot_model()
        super().__init__(config.name, context.clock, model.dof, model.limits.qd_max)
        self.config = config
        self.version = config.fri_version
        control_hz = context.cfg.rates.control_hz if context.cfg is not None else 60.0
        self.control_period_s = 1.0 / control_hz
        margin = config.joint_limit_margin
        limits = IntegratorLimits(q_min=model.limits.q_min + margin, q_max=model.limits.q_max - margin,
                                  qd_max=np.array(self.velocity_limits), qdd_max=config.max_acceleration,
                                  stop_deceleration=config.stop_deceleration)
        self.watchdog_timeout_s = config.watchdog_periods * self.control_period_s
        self.spec = ReplyLoopSpec(
            name=config.name, version=config.fri_version, dof=self.dof, controller_host=config.controller_host,
            send_period_s=config.send_period_ms * 1e-3, receive_timeout_s=config.receive_timeout,
            watchdog_timeout_s=self.watchdog_timeout_s, limits=limits,
            min_quality=int(ConnectionQuality[config.min_quality]), priority=config.reply_priority,
            cpu=config.reply_cpu)
        self.reply_mode = config.reply_loop
        self.errors = _ChannelCounters(self)
        self._channel: Channel | None = None
        self._process: subprocess.Popen | None = None
        self._parent_end: int | None = None
        self._thread: threading.Thread | None = None
        self._thread_sock: socket.socket | None = None
        self._address: tuple[str, int] | None = None
        self._cmd_lock = threading.Lock()
        self._read_lock = threading.Lock()
        self._cache_joints = -1.0
        self._cache_sample: JointState | None = None
        self._last_cmd_stamp: float | None = None
        self._extra_events: list[SafetyEvent] = []
        self._loop_dead_reported = False
        self._capture_next = 0  # the sample ring's index drain() reads from next
        self._perf_offset: float | None = None  # cell clock - perf_counter, measured once per connection

    # -- lifecycle ------------------------------------------------------------------------------------
    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) the socket is bound to while connected (the port is the one to give the controller)."""
        return self._address if self._connected or self._channel is not None else None

    @property
    def reply_loop_alive(self) -> bool:
        if self._process is not None:
            return self._process.poll() is None
        return self._thread is not None and self._thread.is_alive()

    def _bind(self) -> socket.socket:
        """The arm's UDP socket, without SO_REUSEADDR: a port another process (or arm) holds is refused, not
        shared (two sockets on one port would split the controller's datagrams between them)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.config.bind_host, self.config.port))
        except OSError as exc:
            sock.close()
            raise OSError(f"{self.name}: cannot bind UDP {self.config.bind_host}:{self.config.port}: {exc} "
                          f"(another FRI client on this port?)") from exc
        return sock

    def _resolve_controller(self) -> None:
        """The reply loop compares each sender's address with the controller's: a name is resolved once, here."""
        host = self.config.controller_host
        try:
            address = socket.gethostbyname(str(host))
        except OSError as exc:
            raise DeviceError(f"{self.name}: cannot resolve controller_host '{host}': {exc}") from exc
        self.spec = dataclasses.replace(self.spec, controller_host=address)

    def _open(self) -> None:
        self._resolve_controller()
        sock = self._bind()
        self._address = sock.getsockname()[:2]
        self._cache_joints, self._cache_sample = -1.0, None
        self._perf_offset = None
        self._last_cmd_stamp = None
        self._loop_dead_reported = False
        try:
            if self.reply_mode == "process":
                self._start_process(sock)
            else:
                self._start_thread(sock)
        except BaseException:
            self._teardown()
            raise

    def _start_process(self, sock: socket.socket) -> None:
        ch = self._channel = Channel(self.dof, shared=True)
        reader, writer = os.pipe()
        self._parent_end = writer
        cmd = [sys.executable, "-m", "dpaftg_ctrl.drivers.fri.reply_loop", "--spec", spec_to_json(self.spec),
               "--socket-fd", str(sock.fileno()), "--channel-fd", str(ch.fileno()), "--parent-fd", str(reader)]
        try:
            self._process = subprocess.Popen(cmd, pass_fds=(sock.fileno(), ch.fileno(), reader),
                                             stdin=subprocess.DEVNULL)
        finally:
            os.close(reader)
            sock.close()  # the reply process has its own copy of the socket
        proc = self._process
        end = time.monotonic() + START_TIMEOUT_S
        while ch.ready == ch_mod.READY_NOT_YET:
            if proc.poll() is not None:
                raise DeviceError(f"{self.name}: the FRI reply process exited at start (code {proc.returncode})")
            if time.monotonic() > end:
                raise DeviceError(f"{self.name}: the FRI reply process did not start within {START_TIMEOUT_S} s")
            time.sleep(0.002)
        self._log_scheduling(ch.sched)

    def _start_thread(self, sock: socket.socket) -> None:
        ch = self._channel = Channel(self.dof, shared=False)
        self._thread_sock = sock
        loop = ReplyLoop(self.spec, sock, ch)
        self._thread = threading.Thread(target=loop.run, name=f"fri-{self.name}", daemon=True)
        self._thread.start()
        end = time.monotonic() + START_TIMEOUT_S  # as in process mode: connected = the loop is listening
        while ch.ready == ch_mod.READY_NOT_YET and self._thread.is_alive():
            if time.monotonic() > end:
                raise DeviceError(f"{self.name}: the FRI reply thread did not start within {START_TIMEOUT_S} s")
            time.sleep(0.001)

    def _log_scheduling(self, bits: int) -> None:
        if bits & ch_mod.SCHED_FIFO_OK:
            log.info("%s: FRI reply process %d on SCHED_FIFO %d", self.name, self._channel.pid,
                     self.spec.priority)
        elif bits & ch_mod.SCHED_FIFO_DENIED:
            log.info("%s: SCHED_FIFO %d not permitted for the FRI reply process: normal scheduling "
                     "(grant CAP_SYS_NICE or an rtprio limit to get it)", self.name, self.spec.priority)
        if bits & ch_mod.AFFINITY_DENIED:
            log.info("%s: could not pin the FRI reply process to CPU %s", self.name, self.spec.cpu)

    def _close(self) -> None:
        self._teardown()

    def _teardown(self) -> None:
        ch = self._channel
        if ch is not None:
            ch.request_stop()
        if self._process is not None:
            try:
                self._process.wait(timeout=_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait(timeout=_STOP_TIMEOUT_S)
            self._process = None
        if self._thread is not None:
            self._thread.join(timeout=_STOP_TIMEOUT_S)
            self._thread = None
        if self._thread_sock is not None:
            self._thread_sock.close()
            self._thread_sock = None
        if self._parent_end is not None:
            os.close(self._parent_end)
            self._parent_end = None
        if ch is not None:
            self.errors.absorb(ch)
            self._final_detail = self._detail_from(ch)
            ch.close()
            self._channel = None

    # -- Robot interface ------------------------------------------------------------------------------
    def _read(self) -> JointState | None:
        ch = self._channel
        if ch is None:
            return None
        with self._read_lock:
            got = ch.read_state()
            if got is None:
                return self._cache_sample
            _, st = got
            n = st[ch_mod.ST_JOINTS]
            if not n > 0 or n == self._cache_joints:
                return self._cache_sample
            sl = ch.layout.slices
            stamp = self._cell_time(float(st[ch_mod.ST_RX]))
            dev = float(st[ch_mod.ST_DEVICE_TIME])
            tau = st[sl["tau"]] if st[ch_mod.ST_HAS_TAU] == 1.0 else None
            self._cache_sample = JointState(stamp, st[sl["q"]], st[sl["qd"]], tau,
                                            None if math.isnan(dev) else dev)
            self._cache_joints = n
            return self._cache_sample

    def _cell_time(self, perf: float) -> float:
        """A reply-loop time (``time.perf_counter``, CLOCK_MONOTONIC in both processes) on the cell clock, by
        one offset per connection: read() and drain() give one sample the same stamp, and consecutive samples
        keep the spacing of their arrivals."""
        off = self._perf_offset
        if off is None:
            before = time.perf_counter()
            now = self.clock.now()
            off = self._perf_offset = now - (before + time.perf_counter()) / 2
        return perf + off

    def _start_capture(self, capacity: int | None) -> None:
        ch = self._channel
        with self._read_lock:
            self._capture_next = 0 if ch is None else ch.sample_count
            # the flag, the capacity and the overflow count; the samples stay in the channel's ring
            self.samples.open(capacity)

    def _drain(self) -> list[JointState]:
        ch = self._channel
        if ch is None:
            return []
        with self._read_lock:
            rows, lost, self._capture_next = ch.read_samples(self._capture_next, self.samples.capacity)
            self.samples.lost(lost)
            if not len(rows):
                return []
        d = self.dof
        out = []
        for r in rows:
            dev = float(r[ch_mod.SA_DEVICE_TIME])
            out.append(JointState(self._cell_time(float(r[ch_mod.SA_RX])), r[3:3 + d],
                                  r[3 + d:3 + 2 * d], r[3 + 2 * d:3 + 3 * d] if r[ch_mod.SA_HAS_TAU] == 1.0 else None,
                                  None if math.isnan(dev) else dev))
        return out

    def _command_velocity(self, qd: np.ndarray) -> None:
        self._write_command(ch_mod.MODE_VELOCITY, np.asarray(qd, dtype=np.float64))

    def _stop(self) -> None:
        self._write_command(ch_mod.MODE_STOP, None)

    def _write_command(self, mode: int, target: np.ndarray | None) -> None:
        ch = self._channel
        if ch is None:
            return
        stamp = time.perf_counter()  # CLOCK_MONOTONIC: the reply loop's watchdog compares it with its own
        with self._cmd_lock:
            ch.write_command(mode, stamp, target)
            if mode == ch_mod.MODE_VELOCITY:
                self._last_cmd_stamp = stamp

    @property
    def commanded_velocity(self) -> np.ndarray:
        """The integrator's joint velocity at the newest datagram (zeros before the first)."""
        return self._command_vector("qd_cmd")

    @property
    def commanded_position(self) -> np.ndarray:
        """The integrator's joint-position command at the newest datagram (NaN before the first)."""
        return self._command_vector("q_cmd")

    def _command_vector(self, name: str) -> np.ndarray:
        ch = self._channel
        got = None if ch is None else ch.read_state()
        if got is None:
            return np.zeros(self.dof) if name == "qd_cmd" else np.full(self.dof, np.nan)
        v = got[1][ch.layout.slices[name]]  # type: ignore[union-attr]
        return np.nan_to_num(v, nan=0.0) if name == "qd_cmd" else v

    def reply_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Per reply of the current connection (the newest 131072): decode-to-send and kernel-receive-to-send
        times (s)."""
        ch = self._channel
        if ch is None:
            return np.zeros(0), np.zeros(0)
        return ch.ring_values()

    def drain_events(self) -> list[SafetyEvent]:
        """Events since the last call (session changes, quality, watchdog, connection), oldest first."""
        ch = self._channel
        out: list[SafetyEvent] = []
        if ch is not None:
            now_perf, now_cell = time.perf_counter(), self.clock.now()
            for e in ch.pop_events():
                try:
                    stamp = now_cell - max(0.0, now_perf - float(e["t"]))
                    out.append(SafetyEvent(stamp, SafetyEventKind(e["kind"]), Severity[e["severity"]],
                                           e["source"], e["message"], e.get("data") or {}))
                except (KeyError, ValueError, TypeError):
                    self.errors.inc("internal_errors")
        self._check_loop_alive()
        out.extend(self._extra_events)
        self._extra_events.clear()
        return out

    def _check_loop_alive(self) -> bool:
        alive = self.reply_loop_alive
        if not alive and self._connected and not self._loop_dead_reported:
            self._loop_dead_reported = True
            self._extra_events.append(SafetyEvent(self.clock.now(), SafetyEventKind.DEVICE_FAULT, Severity.STOP,
                                                  self.name, "the FRI reply loop exited: the arm is no longer "
                                                             "answered", {"mode": self.reply_mode}))
        return alive

    # -- health ---------------------------------------------------------------------------------------
    def _state(self) -> str:
        if not self._connected:
            return "closed"
        ch = self._channel
        if ch is None or not self._check_loop_alive():
            return "fault: reply loop exited"
        got = ch.read_state()
        if got is None:
            return "waiting_for_controller"
        st = got[1]
        if st[ch_mod.ST_LOST] == 1.0:
            return "connection_lost"
        s = st[ch_mod.ST_SESSION]
        return "waiting_for_controller" if math.isnan(s) else SessionState(int(s)).name

    def _detail_from(self, ch: Channel) -> dict[str, Any]:
        got = ch.read_state()
        st = got[1] if got is not None else np.full(ch.layout.state[1] - ch.layout.state[0], np.nan)
        s, qual, tp = st[ch_mod.ST_SESSION], st[ch_mod.ST_QUALITY], st[ch_mod.ST_TRACKING]
        stamp = self._last_cmd_stamp
        stale = stamp is None or time.perf_counter() - stamp > self.watchdog_timeout_s
        out: dict[str, Any] = {
            "session_state": None if math.isnan(s) else SessionState(int(s)).name,
            "quality": None if math.isnan(qual) else ConnectionQuality(int(qual)).name,
            "tracking_performance": None if math.isnan(tp) else float(tp),
            "fri_version": self.version,
            "reply_loop": self.reply_mode,
            "watchdog_expired": bool(st[ch_mod.ST_WATCHDOG] == 1.0) or stale,
            "holding": bool(st[ch_mod.ST_HOLD] == 1.0),
            "scheduling": _describe_sched(ch.sched, self.spec) if self.reply_mode == "process" else "thread",
        }
        out.update(ch.counter_snapshot(STAT_COUNTERS))
        out["events_lost"] += ch.events_lost_read
        return out

    def _detail(self) -> dict[str, Any]:
        ch = self._channel
        if ch is None:
            return dict(getattr(self, "_final_detail", {}))
        return self._detail_from(ch)


def _describe_sched(bits: int, spec: ReplyLoopSpec) -> str:
    parts = []
    if bits & ch_mod.SCHED_FIFO_OK:
        parts.append(f"SCHED_FIFO {spec.priority}")
    elif bits & ch_mod.SCHED_FIFO_DENIED:
        parts.append("SCHED_OTHER (FIFO denied)")
    else:
        parts.append("SCHED_OTHER")
    if bits & ch_mod.AFFINITY_OK:
        parts.append(f"cpu {spec.cpu}")
    if bits & ch_mod.GC_FROZEN:
        parts.append("gc frozen")
    return ", ".join(parts)
