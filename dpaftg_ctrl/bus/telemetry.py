"""Telemetry of the control loop onto the bus: it never blocks the loop, and never costs it the encoding.

The control thread only hands each tick's :class:`~dpaftg_ctrl.runtime.tick.TickInfo` (immutable arrays) to a
bounded queue (a few microseconds); a publisher thread encodes and puts. When the queue is full (the bus or
the publisher cannot keep up) the tick's telemetry is dropped and counted, and the loop goes on; zenoh's
congestion control DROP does the same further down. Each tick publishes the joint states, wrenches, gripper
states and filtered commands, then a ``status`` record last (the planner node closes one history row on it).
Events and task contexts go out through the same queue, in order.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from dpaftg_ctrl.bus.codec import (
    STATUS_FILTER_ACTIVE,
    STATUS_HOLDING,
    STATUS_STOPPED,
    EventMsg,
    GripperMsg,
    JointStateMsg,
    StatusMsg,
    TaskMsg,
    VectorMsg,
    WrenchMsg,
)
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.bus.session import next_sequence_base
from dpaftg_ctrl.types import SafetyEvent

__all__ = ["ControlTelemetry"]

log = logging.getLogger(__name__)
QUEUE_TICKS = 16  # ~0.27 s at 60 Hz: more backlog than that is no longer "live" telemetry


class ControlTelemetry:
    """Publishes one cell's control-rate telemetry on ``session`` (a zenoh session it does not own).

    ``threaded=False`` encodes and puts in the caller's thread (tests, tools without a loop to protect).
    """

    def __init__(self, session: Any, keys: Keys, robots: list[str], sensors: list[str], grippers: list[str],
                 *, threaded: bool = True, queue_ticks: int = QUEUE_TICKS) -> None:
        import zenoh

        def pub(key: str) -> Any:
            return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP, express=True)

        self.keys = keys
        self._joints = {r: pub(keys.joints(r)) for r in robots}
        self._wrench = {s: pub(keys.wrench(s)) for s in sensors}
        self._gripper = {g: pub(keys.gripper(g)) for g in grippers}
        self._command = {r: pub(keys.command(r)) for r in robots}
        self._status = pub(keys.status)
        self._event = session.declare_publisher(keys.event, congestion_control=zenoh.CongestionControl.DROP)
        self._task = session.declare_publisher(keys.task, congestion_control=zenoh.CongestionControl.DROP)
        self._seq = next_sequence_base()
        self._event_seq = self._seq
        self._task_seq = self._seq
        self.errors = 0
        self.published = 0
        self.dropped = 0  # ticks (or task contexts) not published because the queue was full
        self.holding = False
        self.max_pending = max(1, int(queue_ticks))
        self._pending: deque[tuple[str, int, Any, bool]] = deque()
        self._wake = threading.Event()
        self._queued = 0  # written by the control thread only
        self._done = 0  # written by the publisher thread only
        self._halt = False
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="dpaftg-telemetry", daemon=True)
            self._thread.start()

    # -- the control thread's side ---------------------------------------------------------------------
    def _enqueue(self, what: str, seq: int, item: Any, critical: bool = False) -> None:
        if self._thread is None:
            self._publish(what, seq, item, self.holding)
            return
        if not critical and len(self._pending) >= self.max_pending:
            self.dropped += 1
            if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                log.warning("telemetry queue full: %d items dropped so far", self.dropped)
            return
        self._queued += 1
        self._pending.append((what, seq, item, self.holding))
        self._wake.set()

    def publish_tick(self, info: Any) -> None:
        self._seq += 1
        self._enqueue("tick", self._seq, info)

    def publish_event(self, event: SafetyEvent) -> None:
        """Events are never dropped for a full queue (they are rare, and the safety record needs them)."""
        self._event_seq += 1
        self._enqueue("event", self._event_seq, event, critical=True)

    def publish_task(self, stamp: float, context: Mapping[str, Any]) -> None:
        """The task as a demonstrator sees it (a simulated cell's ``task_context``), for a remote planner."""
        self._task_seq += 1
        self._enqueue("task", self._task_seq, (float(stamp), dict(context)))

    def put_encoded(self, what: str, raw: bytes) -> None:
        """Put an event or task message another process encoded (the bus bridge), on this node's publisher."""
        self._put({"event": self._event, "task": self._task}[what], raw)

    def flush(self, timeout: float = 1.0) -> bool:
        """Wait until everything queued so far went out; False on timeout."""
        target = self._queued
        deadline = time.monotonic() + timeout
        while self._thread is not None and self._done < target:
            if time.monotonic() > deadline or not self._thread.is_alive():
                return False
            time.sleep(0.001)
        return True

    # -- the publisher thread --------------------------------------------------------------------------
    def _run(self) -> None:
        pending = self._pending
        while True:
            self._wake.wait()
            self._wake.clear()
            while pending:
                what, seq, item, holding = pending.popleft()
                self._publish(what, seq, item, holding)
                self._done += 1
            if self._halt:
                return

    def _put(self, publisher: Any, payload: bytes) -> None:
        try:
            publisher.put(payload)
            self.published += 1
        except Exception as exc:  # drop, count, go on
            self.errors += 1
            if self.errors <= 3:
                log.warning("telemetry put failed (%s); dropped", exc)

    def _publish(self, what: str, seq: int, item: Any, holding: bool) -> None:
        try:
            if what == "tick":
                self._publish_tick(seq, item, holding)
            elif what == "event":
                self._put(self._event, EventMsg(seq, item).encode())
            else:
                stamp, context = item
                self._put(self._task, TaskMsg(seq, stamp, context).encode())
        except Exception as exc:  # an unencodable value: count it, never take the publisher thread down
            self.errors += 1
            if self.errors <= 3:
                log.warning("telemetry %s not encodable (%s); dropped", what, exc)

    def _publish_tick(self, seq: int, info: Any, holding: bool) -> None:
        t = info.t
        obs = info.obs
        if obs is not None:
            for name, pub in self._joints.items():
                js = obs.joints.get(name)
                if js is not None:
                    self._put(pub, JointStateMsg(seq, js.stamp, js.q, js.qd).encode())
            for name, pub in self._wrench.items():
                w = obs.wrenches.get(name)
                if w is not None:
                    self._put(pub, WrenchMsg(seq, w.stamp, np.concatenate((w.force, w.torque))).encode())
            for name, pub in self._gripper.items():
                g = obs.grippers.get(name)
                if g is not None:
                    self._put(pub, GripperMsg(seq, g.stamp, g.width, g.velocity, g.force, g.grasped).encode())
        for name, pub in self._command.items():
            cmd = info.command.get(name)
            if cmd is not None:
                self._put(pub, VectorMsg(seq, t, cmd, flags=int(info.filter_active)).encode())
        slot = info.plan
        flags = ((STATUS_STOPPED if info.stopped else 0) | (STATUS_FILTER_ACTIVE if info.filter_active else 0)
                 | (STATUS_HOLDING if holding else 0))
        self._put(self._status, StatusMsg(
            seq, t, info.index, slot.skill if slot is not None else -1, slot.version if slot is not None else 0,
            flags, slot.age(t) if slot is not None else -1.0, float(info.costs.get("control", 0.0))).encode())

    def close(self) -> None:
        """Publish what is queued, stop the publisher thread, undeclare."""
        if self._thread is not None:
            self.flush(1.0)
            self._halt = True
            self._wake.set()
            self._thread.join(1.0)
        for pub in (*self._joints.values(), *self._wrench.values(), *self._gripper.values(),
                    *self._command.values(), self._status, self._event, self._task):
            with contextlib.suppress(Exception):
                pub.undeclare()
