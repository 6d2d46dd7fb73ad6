"""``KukaFriRobot``: an FRI client for one LBR iiwa behind the Robot interface (type ``kuka_fri``).

One UDP socket per arm, bound to the configured port (30200 / 30201 by default). A receive thread answers
every monitoring datagram at once (decode -> :class:`~dpaftg_ctrl.drivers.fri.session.FriSession` -> encode ->
``sendto`` the sender of that datagram), then publishes the joint state. The control thread only sets the
joint-velocity target (``command_velocity``), which the session integrates into joint-position commands at the
FRI rate. Nothing a datagram contains can raise out of the thread: every fault is counted by name in
``health().errors``.
"""

from __future__ import annotations

import collections
import socket
import threading
import time
from typing import Any

import numpy as np

from dpaftg_ctrl.devices import ErrorCounters, LatestSample, Robot
from dpaftg_ctrl.drivers.fri.config import KukaFriConfig
from dpaftg_ctrl.drivers.fri.framing import FramingError, pack_datagram, unpack_datagram
from dpaftg_ctrl.drivers.fri.messages import (
    ConnectionQuality,
    DecodeError,
    MonitoringMessage,
    decode_monitoring,
    encode_command,
)
from dpaftg_ctrl.drivers.fri.session import CommandIntegrator, FriSession, IntegratorLimits, WrongMessageId
from dpaftg_ctrl.registry import DeviceContext
from dpaftg_ctrl.types import JointState, SafetyEvent, SafetyEventKind, Severity

__all__ = ["KukaFriRobot"]

ERROR_COUNTERS = ("framing_errors", "decode_errors", "wrong_id", "foreign_sender", "send_errors",
                  "socket_errors", "internal_errors", "connection_lost")
_RECV_BUFFER = 4096  # > 1500: an oversize datagram is read whole and refused, not truncated silently


class KukaFriRobot(Robot):
    def __init__(self, config: KukaFriConfig, context: DeviceContext) -> None:
        from dpaftg_ctrl.robot_model import RobotModel

        model = RobotModel(config.base_pose.matrix(), name=config.model)
        super().__init__(config.name, context.clock, model.dof, model.limits.qd_max)
        self.config = config
        self.version = config.fri_version
        control_hz = context.cell.rates.control_hz if context.cell is not None else 60.0
        self.control_period_s = 1.0 / control_hz
        margin = config.joint_limit_margin
        limits = IntegratorLimits(q_min=model.limits.q_min + margin, q_max=model.limits.q_max - margin,
                                  qd_max=np.array(self.velocity_limits), qdd_max=config.max_acceleration,
                                  stop_deceleration=config.stop_deceleration)
        self.integrator = CommandIntegrator(limits, config.watchdog_periods * self.control_period_s)
        self.session = FriSession(self.integrator, self.dof, config.send_period_ms * 1e-3, config.name,
                                  on_event=self._on_event, min_quality=ConnectionQuality[config.min_quality])
        self.errors = ErrorCounters(*ERROR_COUNTERS)
        self._latest: LatestSample[JointState] = LatestSample()
        self._events: collections.deque[SafetyEvent] = collections.deque(maxlen=1024)
        self._events_lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop_flag = threading.Event()
        self._last_rx_wall: float | None = None
        self._lost = False
        self._prev_q: np.ndarray | None = None
        self._prev_t: float | None = None
        self.received = 0
        self.reply_processing_s: collections.deque[float] = collections.deque(maxlen=400_000)

    # -- lifecycle ------------------------------------------------------------------------------------
    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) the socket is bound to while connected (the port is the one to give the controller)."""
        return None if self._sock is None else self._sock.getsockname()[:2]

    def _open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.config.bind_host, self.config.port))
        except OSError as exc:
            sock.close()
            raise OSError(f"{self.name}: cannot bind UDP {self.config.bind_host}:{self.config.port}: {exc}") from exc
        sock.settimeout(min(0.05, self.config.receive_timeout / 2))
        self._sock = sock
        self._latest.clear()
        self.session.reset()
        self._prev_q = self._prev_t = self._last_rx_wall = None
        self._lost = False
        self._stop_flag.clear()
        self._thread = threading.Thread(target=self._receive_loop, name=f"fri-{self.name}", daemon=True)
        self._thread.start()

    def _close(self) -> None:
        self._stop_flag.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # -- Robot interface ------------------------------------------------------------------------------
    def _read(self) -> JointState | None:
        return self._latest.get()

    def _command_velocity(self, qd: np.ndarray) -> None:
        self.integrator.set_velocity(qd, self.clock.now())

    def _stop(self) -> None:
        self.integrator.stop()

    def drain_events(self) -> list[SafetyEvent]:
        """Events since the last call (session changes, quality, watchdog, connection), oldest first."""
        with self._events_lock:
            out = list(self._events)
            self._events.clear()
            return out

    # -- health ---------------------------------------------------------------------------------------
    def _state(self) -> str:
        if not self._connected:
            return "closed"
        if self._lost:
            return "connection_lost"
        state = self.session.state
        return "waiting_for_controller" if state is None else state.name

    def _detail(self) -> dict[str, Any]:
        s = self.session
        return {
            "session_state": None if s.state is None else s.state.name,
            "quality": None if s.quality is None else s.quality.name,
            "tracking_performance": s.tracking_performance,
            "fri_version": self.version,
            "received": self.received,
            "replies_sent": s.replies_sent,
            "position_commands_sent": s.position_commands_sent,
            "watchdog_expired": self.integrator.watchdog_expired(self.clock.now()),
            "holding": self.integrator.hold,
        }

    # -- receive thread -------------------------------------------------------------------------------
    def _on_event(self, event: SafetyEvent) -> None:
        with self._events_lock:
            self._events.append(event)

    def _receive_loop(self) -> None:
        sock = self._sock
        assert sock is not None
        while not self._stop_flag.is_set():
            try:
                data, addr = sock.recvfrom(_RECV_BUFFER)
            except TimeoutError:
                self._check_silence()
                continue
            except OSError:
                if self._stop_flag.is_set():
                    break
                self.errors.inc("socket_errors")
                continue
            t0 = time.perf_counter()
            try:
                self._on_datagram(sock, data, addr, t0)
            except Exception:  # a bug must not kill the thread that keeps the arm's session alive
                self.errors.inc("internal_errors")

    def _check_silence(self) -> None:
        if self._last_rx_wall is None or self._lost:
            return
        if time.perf_counter() - self._last_rx_wall > self.config.receive_timeout:
            self._lost = True
            self.errors.inc("connection_lost")
            was = self.session.state
            self.session.reset()
            self._on_event(SafetyEvent(self.clock.now(), SafetyEventKind.DEVICE_FAULT, Severity.STOP, self.name,
                                       f"no FRI datagram for {self.config.receive_timeout} s: connection lost",
                                       {"last_state": None if was is None else was.name}))

    def _on_datagram(self, sock: socket.socket, data: bytes, addr: tuple[str, int], t0: float) -> None:
        host = self.config.controller_host
        if host is not None and addr[0] != host:
            self.errors.inc("foreign_sender")
            return
        try:
            msg = decode_monitoring(unpack_datagram(data, self.version), self.version, self.dof)
        except FramingError:
            self.errors.inc("framing_errors")
            return
        except DecodeError:
            self.errors.inc("decode_errors")
            return
        now = self.clock.now()
        try:
            reply = self.session.handle(msg, now)
        except WrongMessageId:
            self.errors.inc("wrong_id")
            return
        except DecodeError:
            self.errors.inc("decode_errors")
            return
        if reply is not None:
            try:
                sock.sendto(pack_datagram(encode_command(reply, self.version, self.dof), self.version), addr)
            except OSError:
                self.errors.inc("send_errors")
            self.reply_processing_s.append(time.perf_counter() - t0)
        self.received += 1
        self._last_rx_wall = t0
        self._lost = False
        self._publish(msg, now)

    def _publish(self, msg: MonitoringMessage, now: float) -> None:
        md = msg.monitor_data
        if md is None or md.measured_joint_position is None:
            return
        q = np.asarray(md.measured_joint_position)
        t_dev = md.time
        t = t_dev if t_dev is not None else now
        qd = np.zeros(self.dof)
        if self._prev_q is not None and self._prev_t is not None and 0 < t - self._prev_t < 0.1:
            qd = (q - self._prev_q) / (t - self._prev_t)  # finite difference over the controller's clock
        self._prev_q, self._prev_t = q, t
        tau = md.measured_torque
        self._latest.put(JointState(now, q, qd, None if tau is None else np.asarray(tau), t_dev))
