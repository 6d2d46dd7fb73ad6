"""The control node's bus I/O in a process of its own, so that zenoh never needs the control loop's GIL.

zenoh-python runs subscriber callbacks on its own threads, which must take the GIL of the process they live
in. In the control process that GIL is held by the 60 Hz tick and, on a simulated cell, by the physics
steps (PyBullet keeps it for a whole ``stepSimulation``), so a plan could wait milliseconds just to be
handed over (measured on this 2-core machine: hand-over p99 5-8 ms with the loop busy 3.5 ms a period,
0.4-1.1 ms with the receiving process idle). The bridge process owns the node's zenoh session: it puts the
telemetry the loop hands it and forwards every plan and e-stop datagram, stamped on arrival, to the loop.

Link: one ``AF_UNIX`` ``SOCK_SEQPACKET`` pair (message boundaries kept; the peer's exit reads as EOF).

- loop -> bridge: ``T`` + one tick record (float64, layout :class:`TickLayout`), ``E`` + an encoded
  :class:`EventMsg`, ``K`` + an encoded :class:`TaskMsg`, ``Q`` (quit). Sent without blocking: a full link
  drops the tick and counts it (events wait in a small backlog, they are never dropped).
- bridge -> loop: ``Y`` (session open), ``P`` / ``S`` + arrival time (u64 ns, monotonic) + the plan or
  e-stop bytes as they came off the bus, ``X`` + text (the bridge failed).

The loop validates every plan itself (:meth:`RemotePlans.accept`: sequence, stamp against its own clock,
shape, finiteness, bounds) when it polls the link at the start of each tick; an e-stop is acted on there,
within one tick. If the bridge dies, plans stop arriving: the plan timeout stops the arms (and the control
node holds); ``alive`` turns False and the cause is logged.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import logging
import os
import socket
import struct
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from dpaftg_ctrl.bus.codec import HEADER, MAX_PLAN_VALUES, MAX_TASK_BYTES, EventMsg, TaskMsg
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.bus.session import next_sequence_base
from dpaftg_ctrl.config.bus import BusConfig
from dpaftg_ctrl.scheduling import set_fifo
from dpaftg_ctrl.types import SafetyEvent

__all__ = ["BusBridge", "TickLayout"]

log = logging.getLogger(__name__)
_NS = struct.Struct("<Q")
# the largest thing on the link: a plan of MAX_PLAN_VALUES doubles (or a task context), with its prefixes
MAX_DATAGRAM = max(HEADER.size + 64 + 8 * MAX_PLAN_VALUES, HEADER.size + MAX_TASK_BYTES) + 16
LINK_BUFFER = 4 * MAX_DATAGRAM
START_TIMEOUT_S = 20.0
_FLAG_STOPPED, _FLAG_ACTIVE, _FLAG_HOLDING, _FLAG_OBS, _FLAG_PLAN = 1, 2, 4, 8, 16
_HEAD = 8  # t, index, flags, skill, plan_version, plan_age, control cost, spare


@dataclass(frozen=True)
class TickLayout:
    """Where each value of a tick sits in the float64 record sent to the bridge."""

    robots: tuple[tuple[str, int], ...]
    sensors: tuple[str, ...]
    grippers: tuple[str, ...]

    @property
    def size(self) -> int:
        return _HEAD + sum(1 + 3 * n for _, n in self.robots) + 7 * len(self.sensors) + 5 * len(self.grippers)

    def pack(self, info: Any, holding: bool) -> np.ndarray:
        rec = np.zeros(self.size)
        slot, obs = info.plan, info.obs
        flags = ((_FLAG_STOPPED if info.stopped else 0) | (_FLAG_ACTIVE if info.filter_active else 0)
                 | (_FLAG_HOLDING if holding else 0) | (_FLAG_OBS if obs is not None else 0)
                 | (_FLAG_PLAN if slot is not None else 0))
        rec[:7] = (info.t, info.index, flags, slot.skill if slot is not None else -1,
                   slot.version if slot is not None else 0, slot.age(info.t) if slot is not None else -1.0,
                   float(info.costs.get("control", 0.0)))
        i = _HEAD
        for name, n in self.robots:
            js = obs.joints.get(name) if obs is not None else None
            if js is not None:
                rec[i] = js.stamp
                rec[i + 1:i + 1 + n] = js.q
                rec[i + 1 + n:i + 1 + 2 * n] = js.qd
            cmd = info.command.get(name)
            if cmd is not None:
                rec[i + 1 + 2 * n:i + 1 + 3 * n] = cmd
            i += 1 + 3 * n
        for name in self.sensors:
            w = obs.wrenches.get(name) if obs is not None else None
            if w is not None:
                rec[i] = w.stamp
                rec[i + 1:i + 4] = w.force
                rec[i + 4:i + 7] = w.torque
            i += 7
        for name in self.grippers:
            g = obs.grippers.get(name) if obs is not None else None
            if g is not None:
                rec[i:i + 5] = (g.stamp, g.width, g.velocity, g.force, float(g.grasped))
            i += 5
        return rec

    def unpack(self, rec: np.ndarray) -> tuple[Any, bool]:
        """A stand-in for the TickInfo with just what :class:`ControlTelemetry` reads, and the holding flag."""
        t, index, flags = float(rec[0]), int(rec[1]), int(rec[2])
        joints, wrenches, grippers, command = {}, {}, {}, {}
        i = _HEAD
        for name, n in self.robots:
            joints[name] = SimpleNamespace(stamp=float(rec[i]), q=rec[i + 1:i + 1 + n], qd=rec[i + 1 + n:i + 1 + 2 * n])
            command[name] = rec[i + 1 + 2 * n:i + 1 + 3 * n]
            i += 1 + 3 * n
        for name in self.sensors:
            wrenches[name] = SimpleNamespace(stamp=float(rec[i]), force=rec[i + 1:i + 4], torque=rec[i + 4:i + 7])
            i += 7
        for name in self.grippers:
            grippers[name] = SimpleNamespace(stamp=float(rec[i]), width=float(rec[i + 1]),
                                             velocity=float(rec[i + 2]), force=float(rec[i + 3]),
                                             grasped=bool(rec[i + 4]))
            i += 5
        obs = SimpleNamespace(joints=joints, wrenches=wrenches, grippers=grippers) if flags & _FLAG_OBS else None
        plan = None
        if flags & _FLAG_PLAN:
            skill, version, age = int(rec[3]), int(rec[4]), float(rec[5])
            plan = SimpleNamespace(skill=skill, version=version, age=lambda _t, a=age: a)
        info = SimpleNamespace(t=t, index=index, obs=obs, command=command, plan=plan,
                               stopped=bool(flags & _FLAG_STOPPED), filter_active=bool(flags & _FLAG_ACTIVE),
                               costs={"control": float(rec[6])})
        return info, bool(flags & _FLAG_HOLDING)

    def to_json(self) -> str:
        return json.dumps({"robots": self.robots, "sensors": self.sensors, "grippers": self.grippers})

    @classmethod
    def from_json(cls, text: str) -> TickLayout:
        d = json.loads(text)
        return cls(tuple((str(r), int(n)) for r, n in d["robots"]), tuple(d["sensors"]), tuple(d["grippers"]))


class BusBridge:
    """Control-loop side of the bridge: the telemetry API of :class:`ControlTelemetry` plus :meth:`poll`."""

    def __init__(self, bus: BusConfig, keys: Keys, layout: TickLayout, *, listen: tuple[str, ...] | None = None,
                 connect: tuple[str, ...] | None = None, start_timeout: float = START_TIMEOUT_S,
                 priority: int | None = None) -> None:
        """``priority``: SCHED_FIFO priority for the bridge and the zenoh threads it starts (where permitted)."""
        self.layout = layout
        self.keys = keys
        self.holding = False
        self.dropped = 0
        self.errors = 0
        self.published = 0  # records handed to the bridge
        self._event_seq = self._task_seq = next_sequence_base()
        self._backlog: deque[bytes] = deque(maxlen=1000)
        self._sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        for s in (self._sock, child_sock):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, LINK_BUFFER)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, LINK_BUFFER)
        self._rx = bytearray(MAX_DATAGRAM)  # received into, not allocated per poll (most polls find nothing)
        self._rx_view = memoryview(self._rx)
        overrides: dict[str, Any] = {}
        if listen is not None:
            overrides["listen"] = list(listen)
        if connect is not None:
            overrides["connect"] = list(connect)
        args = [sys.executable, "-m", "dpaftg_ctrl.bus.bridge", "--fd", str(child_sock.fileno()),
                "--bus", bus.model_dump_json(), "--overrides", json.dumps(overrides), "--prefix", keys.prefix,
                "--cell", keys.cell, "--layout", layout.to_json(), "--parent", str(os.getpid())]
        if priority is not None:
            args += ["--priority", str(int(priority))]
        self._proc = subprocess.Popen(args, pass_fds=(child_sock.fileno(),))
        child_sock.close()
        self.alive = True
        self._wait_ready(start_timeout)
        self._sock.setblocking(False)

    def _wait_ready(self, timeout: float) -> None:
        self._sock.settimeout(timeout)
        try:
            msg = self._recv()
        except TimeoutError:
            self.close()
            raise RuntimeError(f"the bus bridge did not open its zenoh session within {timeout} s") from None
        if msg[:1] != b"Y":
            self.close()
            why = msg[1:].decode("utf-8", "replace") if msg[:1] == b"X" else "it exited"
            raise RuntimeError(f"the bus bridge failed to start: {why}")

    # -- telemetry (the ControlTelemetry API) ----------------------------------------------------------
    def _send(self, payload: bytes) -> bool:
        try:
            self._sock.send(payload)
            self.published += 1
            return True
        except BlockingIOError:
            return False
        except OSError as exc:
            if self.alive:
                log.error("bus bridge link broken (%s): telemetry and plans stop", exc)
            self.alive = False
            return False

    def publish_tick(self, info: Any) -> None:
        while self._backlog and self._send(self._backlog[0]):  # events first, in order
            self._backlog.popleft()
        if not self._send(b"T" + self.layout.pack(info, self.holding).tobytes()):
            self.dropped += 1

    def publish_event(self, event: SafetyEvent) -> None:
        self._event_seq += 1
        raw = b"E" + EventMsg(self._event_seq, event).encode()
        if self._backlog or not self._send(raw):
            self._backlog.append(raw)

    def publish_task(self, stamp: float, context: Any) -> None:
        self._task_seq += 1
        try:
            raw = b"K" + TaskMsg(self._task_seq, stamp, dict(context)).encode()
        except ValueError as exc:
            self.errors += 1
            log.warning("task context not published: %s", exc)
            return
        if not self._send(raw):
            self.dropped += 1

    # -- plans and e-stops from the bus ---------------------------------------------------------------
    def poll(self, plans: Any) -> int:
        """Hand every plan / e-stop that arrived since the last call to ``plans`` (a :class:`RemotePlans`)."""
        n = 0
        while True:
            try:
                msg = self._recv()
            except BlockingIOError:
                return n
            except OSError:
                msg = b""
            if not msg:
                if self.alive:
                    log.error("the bus bridge exited: no more plans or e-stops from the bus")
                self.alive = False
                return n
            kind = msg[:1]
            if kind in (b"P", b"S") and len(msg) >= 1 + _NS.size:
                (recv_ns,) = _NS.unpack_from(msg, 1)
                raw = msg[1 + _NS.size:]
                if kind == b"P":
                    plans.accept(raw, recv_ns)
                else:
                    plans.estop(raw)
                n += 1
            elif kind == b"X":
                log.error("bus bridge: %s", msg[1:].decode("utf-8", "replace"))

    def _recv(self) -> bytes:
        n = self._sock.recv_into(self._rx)
        return bytes(self._rx_view[:n])

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.setblocking(True)
            self._sock.settimeout(1.0)
            for raw in self._backlog:
                self._sock.send(raw)
            self._sock.send(b"Q")
        with contextlib.suppress(OSError):
            self._sock.close()
        try:
            self._proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(2.0)
        self.alive = False


# -- the bridge process ---------------------------------------------------------------------------------
def _bridge_main(fd: int, bus: BusConfig, overrides: dict[str, Any], keys: Keys, layout: TickLayout, *,
                 parent: int, priority: int | None = None) -> int:

    if priority is not None:  # before the session: zenoh's threads inherit the policy of the thread that makes them
        why = set_fifo(priority)
        if why is not None:
            log.info("bus bridge stays at normal priority (SCHED_FIFO %d refused: %s)", priority, why)

    from dpaftg_ctrl.bus.session import open_session
    from dpaftg_ctrl.bus.telemetry import ControlTelemetry

    sock = socket.socket(fileno=fd)
    try:
        session = open_session(bus, **{k: tuple(v) for k, v in overrides.items()})
        telemetry = ControlTelemetry(session, keys, [r for r, _ in layout.robots], list(layout.sensors),
                                     list(layout.grippers), threaded=False)
    except Exception as exc:
        sock.send(b"X" + f"{type(exc).__name__}: {exc}".encode()[:4000])
        return 1

    failed = [0]

    def forward(kind: bytes) -> Any:
        def callback(sample: Any) -> None:
            recv_ns = time.monotonic_ns()
            raw = sample.payload.to_bytes()
            if len(raw) > MAX_DATAGRAM - 1 - _NS.size:  # larger than any valid message: the loop would refuse it
                raw = raw[:HEADER.size]  # so that it is refused (and counted) there, with the reason
            try:
                try:
                    sock.send(kind + _NS.pack(recv_ns) + raw)
                except OSError as exc:
                    if exc.errno != errno.EMSGSIZE:
                        raise
                    sock.send(kind + _NS.pack(recv_ns) + raw[:HEADER.size])  # refused and counted by the loop
            except OSError as exc:
                failed[0] += 1
                if failed[0] in (1, 10, 100) or failed[0] % 1000 == 0:
                    log.warning("bus bridge: %d datagrams not forwarded to the loop (%s)", failed[0], exc)
        return callback

    subs = [session.declare_subscriber(keys.plan, forward(b"P")),
            session.declare_subscriber(keys.estop, forward(b"S"))]
    sock.send(b"Y")
    sock.settimeout(1.0)
    try:
        while True:
            try:
                msg = sock.recv(MAX_DATAGRAM)  # blocks: one allocation per datagram is fine here
            except TimeoutError:
                if os.getppid() != parent:  # the control process is gone
                    return 0
                continue
            except OSError:  # the control process closed the link (with replies it no longer reads)
                return 0
            if not msg or msg[:1] == b"Q":
                return 0
            kind, body = msg[:1], msg[1:]
            try:
                if kind == b"T":
                    info, holding = layout.unpack(np.frombuffer(body, dtype=np.float64))
                    telemetry.holding = holding
                    telemetry.publish_tick(info)
                elif kind == b"E":
                    telemetry.put_encoded("event", body)
                elif kind == b"K":
                    telemetry.put_encoded("task", body)
            except Exception as exc:  # a bad record must not end the bridge
                log.warning("bus bridge: %s record not published: %s", kind, exc)
    finally:
        for ent in subs:
            with contextlib.suppress(Exception):
                ent.undeclare()
        telemetry.close()
        session.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="dpaftg control node: bus I/O process (started by BusBridge)")
    p.add_argument("--fd", type=int, required=True)
    p.add_argument("--bus", required=True)
    p.add_argument("--overrides", default="{}")
    p.add_argument("--prefix", required=True)
    p.add_argument("--cell", required=True)
    p.add_argument("--layout", required=True)
    p.add_argument("--parent", type=int, required=True)
    p.add_argument("--priority", type=int, default=None)
    a = p.parse_args(argv)
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the control process; it tells us to quit
    return _bridge_main(a.fd, BusConfig.model_validate_json(a.bus), json.loads(a.overrides),
                        Keys(a.prefix, a.cell), TickLayout.from_json(a.layout), parent=a.parent,
                        priority=a.priority)


if __name__ == "__main__":
    sys.exit(main())
