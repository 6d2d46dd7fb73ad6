"""Writes a run into an episode (dpaftg_ctrl.recording): the streams and attributes the datasets read.

Streams: ``control`` (each tick), ``wrench/<sensor>`` (native rate, from the sensors' ``drain()``), ``gripper/<name>``,
``camera/<name>`` (frames the planner read), ``plan``, ``timing``, ``shield`` (each tick: ``active``, a bit mask of
the filter's active limits, bit i for the i-th name of the episode attribute ``shield_rows``). The episode
attribute ``gripper_force`` holds the largest force each gripper was commanded with (widths are in ``control``).
A failing write is counted and never stops the control loop (the robot matters more than its log).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import numpy as np

from dpaftg_ctrl.types import Frame, SafetyEvent

__all__ = ["TickRecorder", "flat_payload"]

log = logging.getLogger(__name__)


def flat_payload(payload: Any) -> np.ndarray:
    """The plan payload as a flat float vector (empty when it is not numeric)."""
    if payload is None:
        return np.zeros(0)
    try:
        arr = np.asarray(payload, dtype=np.float64)
    except (TypeError, ValueError):
        return np.zeros(0)
    return arr.reshape(-1)


class TickRecorder:
    """Maps runtime data onto an EpisodeWriter-like object (``append``, ``add_event``, ``set_attrs``, ``close``)."""

    def __init__(self, writer: Any, robot_order: list[str], sensor_order: list[str], gripper_order: list[str],
                 gripper_max: Mapping[str, float], *, sensors: Mapping[str, Any] | None = None) -> None:
        """``sensors``: the force sensors by name; when given, ``wrench/<sensor>`` keeps their native rate
        (every sample ``drain()`` returns), else it holds each new sample the control loop saw."""
        self.writer = writer
        self.sensors = dict(sensors or {})
        self.robot_order = robot_order
        self.sensor_order = sensor_order
        self.gripper_order = gripper_order
        self._last_width = {name: float(gripper_max[name]) for name in gripper_order}
        self._grip_force: dict[str, float] = {}  # the largest force each gripper was commanded with
        self._last_wrench_stamp: dict[str, float] = {}
        self._row_bits: dict[str, int] = {}  # shield row name -> bit, in order of first appearance
        self.errors = 0

    def _safe(self, fn: Any, *args: Any, **kw: Any) -> None:
        try:
            fn(*args, **kw)
        except Exception as exc:
            self.errors += 1
            if self.errors <= 3:
                log.warning("recording failed (%s); the run goes on", exc)

    def attrs(self, **attrs: Any) -> None:
        self._safe(self.writer.set_attrs, **attrs)

    def event(self, event: SafetyEvent) -> None:
        self._safe(self.writer.add_event, event.to_dict())

    def control(self, t: float, obs: Any, *, nominal: Mapping[str, np.ndarray], command: Mapping[str, np.ndarray],
                gripper_cmd: Mapping[str, Any], phase: int, skill: int) -> None:
        for name, cmd in gripper_cmd.items():
            self._last_width[name] = float(cmd.width)
            self._grip_force[name] = max(self._grip_force.get(name, 0.0), float(cmd.max_force))
        joints = obs.joints
        wrenches = obs.wrenches
        row = {
            "action": np.concatenate([nominal[r] for r in self.robot_order]),
            "command": np.concatenate([command[r] for r in self.robot_order]),
            "gripper_cmd": np.array([self._last_width[g] for g in self.gripper_order]),
            "q": np.concatenate([joints[r].q for r in self.robot_order]),
            "qd": np.concatenate([joints[r].qd for r in self.robot_order]),
            "wrench": (np.concatenate([wrenches[s].as_vector() for s in self.sensor_order])
                       if self.sensor_order else np.zeros(0)),
            "phase": int(phase),
            "skill": int(skill),
        }
        self._safe(self.writer.append, "control", t, **row)
        for s in self.sensor_order:
            sensor = self.sensors.get(s)
            if sensor is not None:
                self._native_wrenches(s, sensor)
                continue
            w = wrenches[s]
            if self._last_wrench_stamp.get(s) != w.stamp:
                self._last_wrench_stamp[s] = w.stamp
                self._safe(self.writer.append, f"wrench/{s}", w.stamp, force=w.force, torque=w.torque)
        for g in self.gripper_order:
            gs = obs.grippers.get(g)
            if gs is not None:
                self._safe(self.writer.append, f"gripper/{g}", t, width=gs.width, force=gs.force,
                           grasped=bool(gs.grasped))

    def _native_wrenches(self, name: str, sensor: Any) -> None:
        try:
            samples = sensor.drain()
        except Exception as exc:
            self.errors += 1
            if self.errors <= 3:
                log.warning("draining %s failed (%s); the run goes on", name, exc)
            return
        for w in samples:
            self._safe(self.writer.append, f"wrench/{name}", w.stamp, force=w.force, torque=w.torque)

    def shield(self, t: float, rows: tuple[str, ...]) -> None:
        """The filter's active limits at this tick, as a bit mask over the names seen so far (63 at most)."""
        mask = 0
        for name in rows:
            bit = self._row_bits.get(name)
            if bit is None:
                if len(self._row_bits) >= 63:
                    continue
                bit = self._row_bits[name] = len(self._row_bits)
            mask |= 1 << bit
        self._safe(self.writer.append, "shield", t, active=np.int64(mask))

    def timing(self, t: float, costs: Mapping[str, float]) -> None:
        self._safe(self.writer.append, "timing", t, **{k: float(v) for k, v in costs.items()})

    def frames(self, frames: Mapping[str, Frame]) -> None:
        for name, frame in frames.items():
            self._safe(self.writer.append, f"camera/{name}", frame.stamp, color=frame.color)

    def plan(self, obs_t: float, visible_t: float, payload: Any, skill: int, latency: float) -> None:
        self._safe(self.writer.append, "plan", obs_t, visible_t=float(visible_t), payload=flat_payload(payload),
                   skill=int(skill), latency=float(latency))

    def close(self, **attrs: Any) -> None:
        if self._grip_force:
            attrs = {"gripper_force": dict(self._grip_force), **attrs}
        self._safe(self.writer.close, complete=True, shield_rows=list(self._row_bits), **attrs)
