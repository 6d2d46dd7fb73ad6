"""The safety monitor: the paper's safety stops, checked every control tick after the filter.

``check(obs, command)`` returns events; one with ``Severity.STOP`` means "bring the cell to a controlled stop
now". It stops on:

- a force above ``safety.force_abort`` (3-axis norm ||F|| of the newest sample, the paper's measure);
- a joint within ``safety.monitor_joint_margin`` of the model's joint limit ("joint limit reached");
- a tool point further than ``safety.monitor_workspace_margin`` outside its workspace box (drift);
- a tracking error: the commands are integrated into a reference q (from the first measured q after a reset)
  and compared with the measured q; more than ``safety.tracking_error_limit`` on any joint stops;
- a stale or missing sample: joints, wrenches and grippers of the cell older than ``safety.stale_*_s``
  (obs.stamp - sample.stamp), stamped more than ``safety.future_stamp_tolerance_s`` ahead of it, or absent;
  a non-finite command.

Call ``reset()`` whenever the robots were stopped or re-seeded, so the reference restarts from measurement.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.config.safety import SafetyConfig
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.types import FastObservation, Frame, SafetyEvent, SafetyEventKind, Severity

__all__ = ["SafetyMonitor"]

SOURCE = "safety_monitor"


class SafetyMonitor:
    def __init__(self, config: SafetyConfig, robots: Mapping[str, tuple[RobotModel, str]],
                 force_sensors: tuple[str, ...] = (), grippers: tuple[str, ...] = (),
                 cameras: tuple[str, ...] = ()) -> None:
        """``robots``: name -> (model placed at its base, tool frame)."""
        self.config = config
        self.robots = dict(robots)
        self.force_sensors = tuple(force_sensors)
        self.grippers = tuple(grippers)
        self.cameras = tuple(cameras)
        self._tool_ids = {name: model.frame_id(tool) for name, (model, tool) in self.robots.items()}
        self._boxes = {name: (np.array(box.min, dtype=np.float64), np.array(box.max, dtype=np.float64))
                       for name, box in config.workspace.items()}
        self._reference: dict[str, np.ndarray] | None = None
        self._last_command: dict[str, np.ndarray] = {}
        self._last_stamp: float | None = None

    @classmethod
    def from_config(cls, cell: CellConfig) -> SafetyMonitor:
        robots = {r.name: (r.robot_model(), r.tool_frame) for r in cell.robots}
        return cls(cell.safety, robots, tuple(s.name for s in cell.force_sensors),
                   tuple(g.name for g in cell.grippers), tuple(c.name for c in cell.cameras))

    def reset(self) -> None:
        """Restart the tracking reference from the next measured q."""
        self._reference = None
        self._last_command = {}
        self._last_stamp = None

    # -- checks -----------------------------------------------------------------------------------
    def check(self, obs: FastObservation, command: Mapping[str, np.ndarray]) -> list[SafetyEvent]:
        events: list[SafetyEvent] = []
        try:
            self._check_staleness(obs, events)
            self._check_force(obs, events)
            self._check_joints(obs, events)
            self._check_tracking(obs, command, events)
        except Exception as exc:  # the monitor must report, never raise into the control loop
            events.append(self._event(obs.stamp, SafetyEventKind.DEVICE_FAULT,
                                      f"safety monitor could not evaluate the observation: {exc!r}"))
        return events

    def check_frames(self, stamp: float, frames: Mapping[str, Frame | None]) -> list[SafetyEvent]:
        """Staleness of camera frames (the slow loop's inputs): older than ``stale_camera_s`` or missing."""
        events: list[SafetyEvent] = []
        for name in self.cameras:
            self._stale(stamp, name, "camera", frames.get(name), limit=self.config.stale_camera_s, events=events)
        return events

    def _event(self, stamp: float, kind: SafetyEventKind, message: str, **data: Any) -> SafetyEvent:
        return SafetyEvent(float(stamp), kind, Severity.STOP, SOURCE, message, data)

    def _stale(self, stamp: float, name: str, what: str, sample: Any, *, limit: float,
               events: list[SafetyEvent]) -> bool:
        if sample is None:
            events.append(self._event(stamp, SafetyEventKind.STALE_SENSOR, f"no {what} sample from '{name}'",
                                      device=name, age=None))
            return True
        age = float(stamp) - float(sample.stamp)
        if age < -self.config.future_stamp_tolerance_s:  # a sample that cannot be dated cannot be judged fresh
            events.append(self._event(stamp, SafetyEventKind.STALE_SENSOR,
                                      f"{what} sample from '{name}' is stamped {-age * 1e3:.1f} ms ahead of the "
                                      f"clock (tolerance {self.config.future_stamp_tolerance_s * 1e3:.0f} ms)",
                                      device=name, age=age))
            return True
        if not age <= limit:  # also catches a NaN age
            events.append(self._event(stamp, SafetyEventKind.STALE_SENSOR,
                                      f"{what} sample from '{name}' is {age * 1e3:.1f} ms old "
                                      f"(limit {limit * 1e3:.0f} ms)", device=name, age=age))
            return True
        return False

    def _check_staleness(self, obs: FastObservation, events: list[SafetyEvent]) -> None:
        c = self.config
        for name in self.robots:
            self._stale(obs.stamp, name, "joint", obs.joints.get(name), limit=c.stale_joint_s, events=events)
        for name in self.force_sensors:
            self._stale(obs.stamp, name, "wrench", obs.wrenches.get(name), limit=c.stale_force_s, events=events)
        for name in self.grippers:
            self._stale(obs.stamp, name, "gripper", obs.grippers.get(name), limit=c.stale_gripper_s,
                        events=events)

    def _check_force(self, obs: FastObservation, events: list[SafetyEvent]) -> None:
        for name in self.force_sensors:
            wrench = obs.wrenches.get(name)
            if wrench is None:
                continue
            norm = wrench.force_norm
            if not norm <= self.config.force_abort:
                events.append(self._event(obs.stamp, SafetyEventKind.FORCE_ABORT,
                                          f"|F| = {norm:.1f} N on '{name}' above the abort threshold "
                                          f"{self.config.force_abort:.0f} N", sensor=name, force=norm))

    def _check_joints(self, obs: FastObservation, events: list[SafetyEvent]) -> None:
        margin = self.config.monitor_joint_margin
        for name, (model, _) in self.robots.items():
            js = obs.joints.get(name)
            if js is None:
                continue
            lim = model.limits
            reached = (js.q <= lim.q_min + margin) | (js.q >= lim.q_max - margin)
            if reached.any():
                joints = [int(j) for j in np.flatnonzero(reached)]
                events.append(self._event(obs.stamp, SafetyEventKind.JOINT_LIMIT,
                                          f"'{name}' joints {joints} reached their limits", robot=name,
                                          joints=joints))
            box = self.config.workspace.get(name)
            if box is not None:
                model.update_poses(js.q)  # its own model: the check is independent of the filter
                p = model.frame_position(self._tool_ids[name])
                lo, hi = self._boxes[name]
                outside = float(max((lo - p).max(), (p - hi).max()))
                if outside > self.config.monitor_workspace_margin:
                    events.append(self._event(obs.stamp, SafetyEventKind.WORKSPACE,
                                              f"'{name}' tool point {np.round(p, 3).tolist()} is "
                                              f"{outside * 1e3:.0f} mm outside its workspace box", robot=name,
                                              position=p.tolist()))

    def _check_tracking(self, obs: FastObservation, command: Mapping[str, np.ndarray],
                        events: list[SafetyEvent]) -> None:
        measured = {name: obs.joints[name].q for name in self.robots if name in obs.joints}
        if self._reference is None or self._last_stamp is None:
            self._reference = {name: q.copy() for name, q in measured.items()}
        else:
            dt = float(obs.stamp) - self._last_stamp
            for name, q in measured.items():
                ref = self._reference.get(name)
                if ref is None:
                    self._reference[name] = q.copy()
                    continue
                ref += self._last_command.get(name, 0.0) * max(dt, 0.0)
                error = np.abs(ref - q)
                if not error.max() <= self.config.tracking_error_limit:
                    joint = int(np.argmax(error))
                    events.append(self._event(obs.stamp, SafetyEventKind.TRACKING_ERROR,
                                              f"'{name}' joint {joint} is {error[joint]:.3f} rad from its "
                                              f"commanded position", robot=name, joint=joint,
                                              error=float(error[joint])))
        self._last_stamp = float(obs.stamp)
        self._last_command = {}
        for name in self.robots:
            cmd = command.get(name) if command is not None else None
            v = np.asarray(cmd, dtype=np.float64) if cmd is not None else None
            if v is None or v.shape != (self.robots[name][0].dof,) or not np.isfinite(v).all():
                events.append(self._event(obs.stamp, SafetyEventKind.NON_FINITE_INPUT,
                                          f"command for '{name}' is missing, malformed or not finite",
                                          robot=name))
                continue
            self._last_command[name] = v.copy()
