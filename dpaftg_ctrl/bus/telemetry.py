"""Telemetry of the control loop onto the bus: never blocks the loop (congestion control DROP; errors counted).

Each tick publishes the joint states, wrenches, gripper states and filtered commands, then a ``status``
record last (the planner node closes one history row on it). Events go out as they happen.
"""

from __future__ import annotations

import contextlib
import logging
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
    VectorMsg,
    WrenchMsg,
)
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.bus.session import next_sequence_base
from dpaftg_ctrl.types import SafetyEvent

__all__ = ["ControlTelemetry"]

log = logging.getLogger(__name__)


class ControlTelemetry:
    """Publishes one cell's control-rate telemetry on ``session`` (a zenoh session it does not own)."""

    def __init__(self, session: Any, keys: Keys, robots: list[str], sensors: list[str], grippers: list[str]) -> None:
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
        self._seq = next_sequence_base()
        self._event_seq = self._seq
        self.errors = 0
        self.published = 0
        self.holding = False

    def _put(self, publisher: Any, payload: bytes) -> None:
        try:
            publisher.put(payload)
            self.published += 1
        except Exception as exc:  # drop, count, go on
            self.errors += 1
            if self.errors <= 3:
                log.warning("telemetry put failed (%s); dropped", exc)

    def publish_tick(self, info: Any) -> None:
        self._seq += 1
        seq, t = self._seq, info.t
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
                 | (STATUS_HOLDING if self.holding else 0))
        self._put(self._status, StatusMsg(
            seq, t, info.index, slot.skill if slot is not None else -1, slot.version if slot is not None else 0,
            flags, slot.age(t) if slot is not None else -1.0, float(info.costs.get("control", 0.0))).encode())

    def publish_event(self, event: SafetyEvent) -> None:
        self._event_seq += 1
        self._put(self._event, EventMsg(self._event_seq, event).encode())

    def close(self) -> None:
        for pub in (*self._joints.values(), *self._wrench.values(), *self._gripper.values(),
                    *self._command.values(), self._status, self._event):
            with contextlib.suppress(Exception):
                pub.undeclare()
