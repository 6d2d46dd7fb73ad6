"""The FRI reply loop: the part of the client that must answer every monitoring datagram within the send period.

It owns the UDP socket, the :class:`~dpaftg_ctrl.drivers.fri.session.FriSession` and its
:class:`~dpaftg_ctrl.drivers.fri.session.CommandIntegrator` (so the watchdog and the COMMANDING_ACTIVE rule
live with the code that sends), and talks to ``KukaFriRobot`` only through a
:class:`~dpaftg_ctrl.drivers.fri.channel.Channel`: it reads the newest velocity command (with its stamp) from it
and writes the newest measured state, every measured state (the sample ring), the session's health, counters,
reply timings and events into it.

Per datagram: ``recvmsg`` (with the kernel's receive stamp) -> host filter -> decode -> newest command ->
``session.handle`` -> encode (a template, :mod:`~dpaftg_ctrl.drivers.fri.fastpath`) -> ``sendto`` -> only then
the bookkeeping (state, counters, timings), which the controller does not wait for.

``main`` is the entry point of the reply process (``python -m dpaftg_ctrl.drivers.fri.reply_loop``, started
by ``KukaFriRobot`` with the socket, the channel's memfd and a pipe inherited as file descriptors): a fresh
interpreter with its own GIL, so that nothing the control process runs (policy, safety filter, recorder)
can delay a reply. (Not ``multiprocessing``: its spawn and forkserver methods re-run the user's ``__main__``
in the child, which a driver must not require to be guarded.) The reply process asks for SCHED_FIFO and a
CPU when configured and permitted, freezes and disables the cyclic garbage collector (generation-0
collections run right after a reply, when the loop has a period to spare), and ignores SIGINT: on Ctrl-C
the control process stops the arm, and the reply loop must go on answering while it ramps down. It exits
when the control process asks it to, closes the pipe, exits or dies.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import select
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dpaftg_ctrl.drivers.fri import channel as ch_mod
from dpaftg_ctrl.drivers.fri.channel import Channel
from dpaftg_ctrl.drivers.fri.fastpath import CommandEncoder
from dpaftg_ctrl.drivers.fri.framing import FramingError, unpack_datagram
from dpaftg_ctrl.drivers.fri.messages import ConnectionQuality, DecodeError, MonitoringMessage, decode_monitoring
from dpaftg_ctrl.drivers.fri.netstamp import ANCILLARY_SPACE, enable_kernel_timestamps, kernel_rx_time
from dpaftg_ctrl.drivers.fri.session import CommandIntegrator, FriSession, IntegratorLimits, WrongMessageId
from dpaftg_ctrl.scheduling import set_fifo
from dpaftg_ctrl.types import SafetyEvent, SafetyEventKind, Severity

__all__ = ["ReplyLoop", "ReplyLoopSpec", "main", "process_main", "spec_from_json", "spec_to_json"]

RECV_BUFFER = 4096  # > 1500: an oversize datagram is read whole and refused, not truncated silently
_GC_GEN0 = 2000  # allocations before a generation-0 collection, run after a reply
_PARENT_CHECK_S = 0.2


@dataclass(frozen=True)
class ReplyLoopSpec:
    """Everything the reply loop needs (picklable: it travels to the reply process once, at start)."""

    name: str
    version: str
    dof: int
    controller_host: str | None
    send_period_s: float
    receive_timeout_s: float
    watchdog_timeout_s: float
    limits: IntegratorLimits
    min_quality: int
    priority: int = 0  # SCHED_FIFO priority in the reply process; 0: normal scheduling
    cpu: int | None = None  # pin the reply process to this CPU
    manage_gc: bool = True  # reply process: gc.freeze + gc.disable, generation 0 collected after replies


class ReplyLoop:
    def __init__(self, spec: ReplyLoopSpec, sock: socket.socket, channel: Channel,
                 parent_alive: Callable[[], bool] | None = None) -> None:
        self.spec = spec
        self.sock = sock
        self.ch = channel
        self.parent_alive = parent_alive
        self.integrator = CommandIntegrator(spec.limits, spec.watchdog_timeout_s)
        self.session = FriSession(self.integrator, spec.dof, spec.send_period_s, spec.name,
                                  on_event=self._on_event, min_quality=ConnectionQuality(spec.min_quality))
        self.encoder = CommandEncoder(spec.version, spec.dof)
        self.gc_managed = False
        self._last_rx: float | None = None
        self._lost = False
        self._prev_q: np.ndarray | None = None
        self._prev_t: float | None = None
        self._last_seq: int | None = None
        self._joint_count = 0
        self._next_parent_check = 0.0
        self._replies_published = 0
        self._commands_published = 0
        sl = channel.layout.slices
        self._q, self._qd, self._tau, self._q_cmd, self._qd_cmd = (sl[k] for k in ("q", "qd", "tau", "q_cmd", "qd_cmd"))

    # -- events ---------------------------------------------------------------------------------------
    def _on_event(self, event: SafetyEvent) -> None:
        self.ch.push_event({"t": event.stamp, "kind": event.kind.value, "severity": event.severity.name,
                            "source": event.source, "message": event.message, "data": dict(event.data)})

    # -- the loop -------------------------------------------------------------------------------------
    def run(self) -> None:
        sock, ch = self.sock, self.ch
        enable_kernel_timestamps(sock)
        self._discard_backlog()
        sock.settimeout(min(0.05, self.spec.receive_timeout_s / 2))
        self._publish_health()
        ch.ready = ch_mod.READY_RUNNING
        try:
            while not ch.stop_requested:
                try:
                    data, anc, _, addr = sock.recvmsg(RECV_BUFFER, ANCILLARY_SPACE)
                except TimeoutError:
                    self._idle()
                    continue
                except OSError:
                    if ch.stop_requested:
                        break
                    ch.inc("socket_errors")
                    time.sleep(0.001)  # a socket that fails at once every time must not spin
                    continue
                t0 = time.perf_counter()
                try:
                    self._on_datagram(data, anc, addr, t0)
                except Exception:  # a bug must not kill the loop that keeps the arm's session alive
                    ch.inc("internal_errors")
                if t0 > self._next_parent_check and not self._parent_ok(t0):
                    break
        finally:
            ch.ready = ch_mod.READY_EXITED

    def _discard_backlog(self) -> None:
        """Drop what the kernel queued between bind() and now (a process start takes ~0.2 s): every reply to it
        would be late, and answering it would make the first fresh datagrams late too."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(RECV_BUFFER)
                self.ch.inc("discarded_at_start")
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self.ch.inc("socket_errors")

    def _parent_ok(self, now: float) -> bool:
        self._next_parent_check = now + _PARENT_CHECK_S
        return self.parent_alive is None or self.parent_alive()

    def _idle(self) -> None:
        self._check_silence()
        if self.gc_managed:
            gc.collect(0)
        if not self._parent_ok(time.perf_counter()):
            self.ch.request_stop()

    def _check_silence(self) -> None:
        if self._last_rx is None or self._lost:
            return
        now = time.perf_counter()
        if now - self._last_rx > self.spec.receive_timeout_s:
            self._lost = True
            self.ch.inc("connection_lost")
            was = self.session.state
            self.session.reset()
            self._last_seq = None
            self._on_event(SafetyEvent(now, SafetyEventKind.DEVICE_FAULT, Severity.STOP, self.spec.name,
                                       f"no FRI datagram for {self.spec.receive_timeout_s} s: connection lost",
                                       {"last_state": None if was is None else was.name}))
            self._publish_health()

    def _apply_command(self) -> None:
        cmd = self.ch.poll_command()
        if cmd is None:
            return
        mode, stamp, target = cmd
        if mode == ch_mod.MODE_VELOCITY:
            self.integrator.set_velocity(target, stamp)
        elif mode == ch_mod.MODE_STOP:
            self.integrator.stop()

    def _on_datagram(self, data: bytes, anc: list, addr: tuple[str, int], t0: float) -> None:
        ch, spec = self.ch, self.spec
        host = spec.controller_host
        if host is not None and addr[0] != host:
            ch.inc("foreign_sender")
            return
        try:
            msg = decode_monitoring(unpack_datagram(data, spec.version), spec.version, spec.dof)
            self._apply_command()
            now = time.perf_counter()
            reply = self.session.handle(msg, now)
        except DecodeError as exc:  # framing, decoding, wrong message id: counted, never answered, never raised
            ch.inc("framing_errors" if isinstance(exc, FramingError)
                   else "wrong_id" if isinstance(exc, WrongMessageId) else "decode_errors")
            self._check_silence()
            return
        if reply is not None:
            cd = reply.command_data
            datagram = self.encoder.encode(reply.header.sequence_counter, reply.header.reflected_sequence_counter,
                                           None if cd is None else cd.joint_position)
            try:
                self.sock.sendto(datagram, addr)
            except OSError:
                ch.inc("send_errors")
            t_sent, wall_sent = time.perf_counter(), time.time()
            # -- after the reply: bookkeeping the controller does not wait for --
            k_rx = kernel_rx_time(anc)
            turnaround = wall_sent - k_rx if k_rx is not None else t_sent - t0
            ch.record_reply(t_sent - t0, turnaround)
            if turnaround > spec.send_period_s:
                ch.inc("late_replies")
        ch.inc("received")
        seq = msg.header.sequence_counter
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) & 0xFFFFFFFF
            if 0 < gap < 1 << 16:  # a restart of the controller's counter is not a gap
                ch.inc("sequence_gaps", gap)
        self._last_seq = seq
        self._last_rx = t0
        self._lost = False
        self._publish(msg, t0, now)
        if self.gc_managed and gc.get_count()[0] > _GC_GEN0:
            gc.collect(0)

    # -- publishing -----------------------------------------------------------------------------------
    def _sync_counters(self) -> None:
        s, ch = self.session, self.ch
        if s.replies_sent != self._replies_published:
            ch.inc("replies_sent", s.replies_sent - self._replies_published)
            self._replies_published = s.replies_sent
        if s.position_commands_sent != self._commands_published:
            ch.inc("position_commands_sent", s.position_commands_sent - self._commands_published)
            self._commands_published = s.position_commands_sent

    def _health_scalars(self, st: np.ndarray, now: float) -> None:
        s, integ = self.session, self.integrator
        st[ch_mod.ST_SESSION] = math.nan if s.state is None else int(s.state)
        st[ch_mod.ST_QUALITY] = math.nan if s.quality is None else int(s.quality)
        st[ch_mod.ST_TRACKING] = math.nan if s.tracking_performance is None else s.tracking_performance
        st[ch_mod.ST_LOST] = 1.0 if self._lost else 0.0
        st[ch_mod.ST_WATCHDOG] = 1.0 if integ.watchdog_expired(now) else 0.0
        st[ch_mod.ST_HOLD] = 1.0 if integ.hold else 0.0

    def _publish_health(self) -> None:
        self._sync_counters()
        ch = self.ch
        ch.begin_state()
        self._health_scalars(ch.state, time.perf_counter())
        ch.end_state()

    def _publish(self, msg: MonitoringMessage, t_rx: float, now: float) -> None:
        self._sync_counters()
        md = msg.monitor_data
        q = None if md is None else md.measured_joint_position
        integ = self.integrator
        ch = self.ch
        st = ch.state
        tau, t_sample = None, math.nan
        ch.begin_state()
        try:
            self._health_scalars(st, now)
            if integ.seeded:
                st[self._q_cmd] = integ.position
                st[self._qd_cmd] = integ.velocity
            if q is not None:
                assert md is not None
                t_dev = md.time
                t = t_dev if t_dev is not None else t_rx
                q_arr = np.asarray(q)
                if self._prev_q is not None and self._prev_t is not None and 0 < t - self._prev_t < 0.1:
                    st[self._qd] = (q_arr - self._prev_q) / (t - self._prev_t)  # over the controller's clock
                else:
                    st[self._qd] = 0.0
                self._prev_q, self._prev_t = q_arr, t
                st[self._q] = q_arr
                tau = md.measured_torque
                st[ch_mod.ST_HAS_TAU] = 0.0 if tau is None else 1.0
                if tau is not None:
                    st[self._tau] = tau
                st[ch_mod.ST_RX] = t_rx
                t_sample = math.nan if t_dev is None else t_dev
                st[ch_mod.ST_DEVICE_TIME] = t_sample
                self._joint_count += 1
                st[ch_mod.ST_JOINTS] = self._joint_count
        finally:
            ch.end_state()
        if q is not None:  # every sample, not just the newest: the recorder drains them (KukaFriRobot.drain)
            ch.push_sample(t_rx, t_sample, st[self._q], st[self._qd], None if tau is None else st[self._tau])


# -- the reply process ---------------------------------------------------------------------------------

def _tune(spec: ReplyLoopSpec) -> int:
    """Real-time settings for this process where permitted; returns the channel's scheduling bits."""
    bits = 0
    if spec.cpu is not None:
        try:
            os.sched_setaffinity(0, {spec.cpu})
            bits |= ch_mod.AFFINITY_OK
        except (OSError, AttributeError, ValueError):
            bits |= ch_mod.AFFINITY_DENIED
    if spec.priority > 0:
        bits |= ch_mod.SCHED_FIFO_OK if set_fifo(spec.priority) is None else ch_mod.SCHED_FIFO_DENIED
    return bits


def spec_to_json(spec: ReplyLoopSpec) -> str:
    d = dataclasses.asdict(spec)
    d["limits"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d["limits"].items()}
    return json.dumps(d)


def spec_from_json(text: str) -> ReplyLoopSpec:
    d = json.loads(text)
    lim = d.pop("limits")
    limits = IntegratorLimits(np.array(lim["q_min"]), np.array(lim["q_max"]), np.array(lim["qd_max"]),
                              float(lim["qdd_max"]), float(lim["stop_deceleration"]))
    return ReplyLoopSpec(limits=limits, **d)


def process_main(spec: ReplyLoopSpec, sock: socket.socket, channel: Channel, parent_fd: int) -> None:
    """The reply process. ``parent_fd``: the read end of a pipe the control process never writes to; it
    turns readable (EOF) when the control process closes it, exits or dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    channel.pid = os.getpid()
    bits = _tune(spec)
    poller = select.poll()
    poller.register(parent_fd, select.POLLIN | select.POLLHUP)
    loop = ReplyLoop(spec, sock, channel, parent_alive=lambda: not poller.poll(0))
    if spec.manage_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        loop.gc_managed = True
        bits |= ch_mod.GC_FROZEN
    channel.sched = bits
    try:
        loop.run()
    finally:
        sock.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m dpaftg_ctrl.drivers.fri.reply_loop``: started by ``KukaFriRobot`` with inherited fds."""
    p = argparse.ArgumentParser(prog="python -m dpaftg_ctrl.drivers.fri.reply_loop")
    p.add_argument("--spec", required=True, help="ReplyLoopSpec as JSON")
    p.add_argument("--socket-fd", type=int, required=True)
    p.add_argument("--channel-fd", type=int, required=True)
    p.add_argument("--parent-fd", type=int, required=True)
    args = p.parse_args(argv)
    spec = spec_from_json(args.spec)
    sock = socket.socket(fileno=args.socket_fd)
    channel = Channel(spec.dof, shared=True, fd=args.channel_fd)
    process_main(spec, sock, channel, args.parent_fd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
