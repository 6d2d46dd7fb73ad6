"""The two sides of planner/control split over zenoh.

- :class:`RemotePlans` (control node): subscribes to plans, validates each (sequence within its planner
  session's epoch, stamp, shape, finiteness, bounds) and publishes it into the control loop's
  :class:`PlanBuffer` (a plan the buffer refuses is a refused plan); subscribes to the e-stop
  and stops the cell from the subscriber thread at once (the loop ends at its next tick).
- :class:`PlannerNode` (planner process): keeps the control-rate history from the control node's telemetry,
  reads its own cameras, takes the task context (a simulated cell's workpiece as a demonstrator sees it) from
  the control node's ``task`` messages when the policy needs one, runs ``policy.plan`` at f_plan and
  publishes each plan.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from dpaftg_ctrl.bus.codec import (
    DecodeError,
    EStopMsg,
    EventMsg,
    GripperMsg,
    JointStateMsg,
    PlanMsg,
    SequenceCheck,
    StatusMsg,
    TaskMsg,
    WrenchMsg,
)
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.bus.session import next_sequence_base
from dpaftg_ctrl.policy import Plan, Policy
from dpaftg_ctrl.runtime.history import SensorHistory
from dpaftg_ctrl.runtime.plan_buffer import PlanBuffer
from dpaftg_ctrl.runtime.planning import SlowObservationBuilder, call_planner
from dpaftg_ctrl.runtime.stats import Channel
from dpaftg_ctrl.types import SafetyEvent, SafetyEventKind, Severity

__all__ = ["PlannerNode", "RemotePlans", "plan_from_msg"]

log = logging.getLogger(__name__)
MAX_PAYLOAD_ABS = 1e6
FUTURE_TOLERANCE_S = 0.05
MAX_PLAN_SEQUENCE_JUMP = 1 << 20  # plans a session may lose in a row (5 Hz: 58 h) before its numbers look foreign


def plan_from_msg(msg: PlanMsg) -> Plan:
    payload = None if msg.payload.size == 0 and msg.payload.ndim <= 1 else msg.payload
    return Plan(msg.stamp, payload, {"skill": int(msg.skill)})


class RemotePlans:
    """Control-node side: plans and e-stops from the bus into the loop. Refusals are counted and reported.

    With a ``session`` it subscribes itself (callbacks on zenoh's threads); with ``session=None`` the
    :class:`~dpaftg_ctrl.bus.bridge.BusBridge` feeds :meth:`accept` and :meth:`estop` from the loop thread.
    """

    def __init__(self, session: Any, keys: Keys, buffer: PlanBuffer, clock: Any, *,
                 plan_timeout: float, on_estop: Callable[[str], None],
                 on_refused: Callable[[str], None] | None = None) -> None:
        self.buffer = buffer
        self.clock = clock
        self.plan_timeout = plan_timeout
        self.on_estop = on_estop
        self.on_refused = on_refused
        self.seq = SequenceCheck(max_jump=MAX_PLAN_SEQUENCE_JUMP)  # per planner session (epoch)
        self.shape: tuple[int, ...] | None = None
        self.refused = 0
        self.received = 0
        self.last_reason = ""
        self.handover = Channel()
        self._lock = threading.Lock()
        self._subs = [] if session is None else [session.declare_subscriber(keys.plan, self._on_plan),
                                                 session.declare_subscriber(keys.estop, self._on_estop)]

    def _refuse(self, why: str) -> None:
        self.refused += 1
        self.last_reason = why
        if self.refused <= 5 or self.refused % 100 == 0:
            log.warning("plan from the bus refused (%d so far): %s", self.refused, why)
        if self.on_refused is not None:
            self.on_refused(why)

    def _on_plan(self, sample: Any) -> None:
        self.accept(sample.payload.to_bytes(), time.monotonic_ns())

    def accept(self, raw: bytes, recv_ns: int) -> bool:
        """Validate one plan datagram that arrived at ``recv_ns`` (monotonic) and publish it; False if refused."""
        try:
            msg = PlanMsg.decode(raw)
        except DecodeError as exc:
            self._refuse(str(exc))
            return False
        with self._lock:
            self.handover.add((recv_ns - msg.sent_ns) * 1e-9)
            now = self.clock.now()
            if msg.stamp > now + FUTURE_TOLERANCE_S:
                self._refuse(f"plan stamp {msg.stamp:.3f} is ahead of the control clock ({now:.3f})")
                return False
            if now - msg.stamp > self.plan_timeout:
                self._refuse(f"plan observed at {msg.stamp:.3f} is older than the timeout at {now:.3f}")
                return False
            if msg.skill < -1:
                self._refuse(f"skill index {msg.skill} < -1")
                return False
            if msg.payload.size and float(np.max(np.abs(msg.payload))) > MAX_PAYLOAD_ABS:
                self._refuse(f"plan payload beyond +-{MAX_PAYLOAD_ABS:g}")
                return False
            if self.shape is None:
                self.shape = msg.payload.shape
            elif msg.payload.shape != self.shape:
                self._refuse(f"plan payload shape {msg.payload.shape} differs from {self.shape}")
                return False
            if not self.seq.accept("plan", msg.seq, msg.epoch):
                self._refuse(f"plan sequence {msg.seq} of planner session {msg.epoch:#x} is not after "
                             f"{self.seq.last['plan']}, or more than {MAX_PLAN_SEQUENCE_JUMP} after it")
                return False
            slot = self.buffer.publish(plan_from_msg(msg), now, (recv_ns - msg.sent_ns) * 1e-9)
            if slot is None:  # the buffer holds a plan from a newer observation
                current = self.buffer.latest()
                self._refuse(f"plan observed at {msg.stamp:.3f} is older than the current plan's "
                             f"{current.obs_t if current is not None else float('nan'):.3f}")
                return False
            self.received += 1
            return True

    def _on_estop(self, sample: Any) -> None:
        self.estop(sample.payload.to_bytes())

    def estop(self, raw: bytes) -> None:
        try:
            msg = EStopMsg.decode(raw)
        except DecodeError as exc:
            # a malformed e-stop still stops: better a needless stop than a missed one
            self.on_estop(f"malformed e-stop message ({exc})")
            return
        if msg.engaged:
            self.on_estop(msg.reason or "e-stop")

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(Exception):
                sub.undeclare()


class PlannerNode:
    """Planner process: history from telemetry, cameras of its own (``cell`` built with cameras only)."""

    def __init__(self, session: Any, keys: Keys, cfg: Any, policy: Policy, cameras: dict[str, Any], *,
                 dofs: dict[str, int], stale_s: float = 0.1, clock: Callable[[], float] = time.monotonic) -> None:
        import zenoh

        self.cfg = cfg
        self.policy = policy
        self.keys = keys
        req = policy.requirements
        self.robots = list(dofs)
        self.sensors = [s.name for s in cfg.force_sensors]
        self.grippers = [g.name for g in cfg.grippers]
        self.history = SensorHistory(dofs, self.sensors, self.grippers,
                                     capacity=max(2, req.history_steps * req.history_stride + 1))
        self.needs_context = bool(req.needs_context)
        self._context: dict[str, Any] | None = None
        self._context_wall: float | None = None
        self.slow = SlowObservationBuilder(self.history, cameras, req, self._task_context if self.needs_context
                                           else None, cfg.safety.stale_camera_s)
        self.period = 1.0 / cfg.rates.planner_hz
        self.stale_s = stale_s
        self.context_stale_s = max(1.0, 5.0 * self.period)  # published at f_plan; a few may be dropped
        self._wall = clock
        self._lock = threading.Lock()
        self._q = {r: np.zeros(n) for r, n in dofs.items()}
        self._w = {s: np.zeros(6) for s in self.sensors}
        self._g = dict.fromkeys(self.grippers, 0.0)
        self._seen: set[str] = set()
        self._last_status_wall: float | None = None
        self._last_status_stamp = 0.0
        self.seq = SequenceCheck()
        self.errors = 0
        self.plans = 0
        self._pub_plan = session.declare_publisher(keys.plan, congestion_control=zenoh.CongestionControl.BLOCK,
                                                   express=True)
        self._pub_event = session.declare_publisher(keys.event, congestion_control=zenoh.CongestionControl.DROP)
        self.epoch = secrets.randbits(64)  # this planner session: the control node compares numbers within it
        self._plan_seq = 0
        self._event_seq = next_sequence_base()
        self._subs = [session.declare_subscriber(f"{keys.prefix}/{keys.cell}/{topic}/*", self._on_sample)
                      for topic in ("joints", "wrench", "gripper")]
        self._subs.append(session.declare_subscriber(keys.status, self._on_status))
        if self.needs_context:
            self._subs.append(session.declare_subscriber(keys.task, self._on_task))
        self._halt = threading.Event()

    # -- observations from the bus ------------------------------------------------------------------
    def _on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            topic, device = self.keys.topic(key)
            raw = sample.payload.to_bytes()
            if topic == "joints" and device in self._q:
                msg = JointStateMsg.decode(raw)
                if msg.q.shape != self._q[device].shape:
                    raise DecodeError(f"{device}: {msg.q.shape[0]} joints, expected {self._q[device].shape[0]}")
                value: Any = msg.q
            elif topic == "wrench" and device in self._w:
                msg = WrenchMsg.decode(raw)
                value = msg.wrench
            elif topic == "gripper" and device in self._g:
                msg = GripperMsg.decode(raw)
                value = msg.width
            else:
                return
        except (DecodeError, ValueError) as exc:
            self.errors += 1
            log.warning("telemetry refused on %s: %s", key, exc)
            return
        if not self.seq.accept(key, msg.seq):
            return
        with self._lock:
            {"joints": self._q, "wrench": self._w, "gripper": self._g}[topic][device] = value
            self._seen.add(f"{topic}/{device}")

    def _decode(self, sample: Any, decoder: Callable[[bytes], Any], what: str) -> Any:
        """The decoded message, or None (counted and logged) when the bus carried something malformed."""
        try:
            return decoder(sample.payload.to_bytes())
        except DecodeError as exc:
            self.errors += 1
            log.warning("%s refused: %s", what, exc)
            return None

    def _on_status(self, sample: Any) -> None:
        msg = self._decode(sample, StatusMsg.decode, "status")
        if msg is None:
            return
        need = len(self._q) + len(self._w) + len(self._g)
        with self._lock:
            if len(self._seen) < need:
                return
            if self._last_status_wall is not None and msg.stamp <= self._last_status_stamp:
                if msg.stamp < self._last_status_stamp - 1.0:  # the control node restarted its clock
                    self.history.clear()
                else:
                    return
            self.history.append(msg.stamp, self._q, self._w, self._g)
            self._last_status_wall = self._wall()
            self._last_status_stamp = msg.stamp

    def _on_task(self, sample: Any) -> None:
        msg = self._decode(sample, TaskMsg.decode, "task context")
        if msg is None:
            return
        if not self.seq.accept("task", msg.seq):  # a restarted control node counts on upwards (session.py)
            return
        with self._lock:
            self._context = msg.context
            self._context_wall = self._wall()

    def _task_context(self) -> dict[str, Any]:
        with self._lock:
            context = self._context
        if context is None:
            raise RuntimeError("no task context from the control node yet")
        return context

    # -- planning -------------------------------------------------------------------------------------
    def _publish_event(self, event: SafetyEvent) -> None:
        self._event_seq += 1
        try:
            self._pub_event.put(EventMsg(self._event_seq, event).encode())
        except Exception as exc:
            log.warning("event publish failed: %s", exc)

    def plan_once(self) -> bool:
        """One planning step, if the control node's telemetry is fresh. True when a plan was published."""
        with self._lock:
            fresh = self._last_status_wall is not None and self._wall() - self._last_status_wall < self.stale_s
            now = self._last_status_stamp
            context_fresh = not self.needs_context or (
                self._context_wall is not None and self._wall() - self._context_wall < self.context_stale_s)
        if not fresh or not context_fresh:
            return False
        slow = self.slow.build(now)
        if isinstance(slow, SafetyEvent):
            self._publish_event(slow)
            return False
        outcome = call_planner(self.policy, slow, now)
        if outcome.plan is None:
            self._publish_event(outcome.event)  # type: ignore[arg-type]
            return False
        payload = outcome.plan.payload
        try:
            arr = np.zeros(0) if payload is None else np.asarray(payload, dtype=np.float64)
            self._plan_seq += 1
            info = outcome.plan.info or {}
            msg = PlanMsg(self._plan_seq, outcome.plan.stamp, arr, int(info.get("skill", -1)), epoch=self.epoch)
            self._pub_plan.put(msg.encode())
        except (TypeError, ValueError) as exc:
            self._publish_event(SafetyEvent(now, SafetyEventKind.PLANNER_ERROR, Severity.WARNING, "planner_node",
                                            f"plan cannot go on the bus: {exc}"))
            return False
        self.plans += 1
        return True

    def run(self, duration: float | None = None) -> None:
        """Plan at f_plan (wall clock) until ``stop()`` or ``duration`` seconds."""
        t0 = self._wall()
        t_next = t0
        while not self._halt.is_set() and (duration is None or self._wall() - t0 < duration):
            self.plan_once()
            t_next += self.period
            delay = t_next - self._wall()
            if delay < 0:
                t_next = self._wall()
            elif self._halt.wait(delay):
                break

    def stop(self) -> None:
        self._halt.set()

    def close(self) -> None:
        self.stop()
        for ent in (*self._subs, self._pub_plan, self._pub_event):
            with contextlib.suppress(Exception):
                ent.undeclare()
