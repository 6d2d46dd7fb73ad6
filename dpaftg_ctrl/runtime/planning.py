"""The slow loop's pieces shared by every mode: building the slow observation, calling and checking the planner.

Camera frames are read here only, at the planner rate, for the cameras the policy's requirements name (and,
while recording, for the other cameras too: demonstrations need every view, whatever the expert uses).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from dpaftg_ctrl.devices import Camera
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.runtime.history import SensorHistory
from dpaftg_ctrl.types import Frame, Intrinsics, SafetyEvent, SafetyEventKind, Severity, SlowObservation

__all__ = ["PlanOutcome", "SlowObservationBuilder", "call_planner", "check_plan", "resize_frame"]


def resize_frame(frame: Frame, size: tuple[int, int] | None) -> Frame:
    """Nearest-neighbour resize to (height, width), intrinsics scaled to match; the frame itself if no change."""
    if size is None or frame.shape == tuple(size):
        return frame
    h, w = size
    src_h, src_w = frame.shape
    rows = (np.arange(h) * src_h // h).astype(np.intp)
    cols = (np.arange(w) * src_w // w).astype(np.intp)
    color = np.ascontiguousarray(frame.color[rows][:, cols])
    depth = None if frame.depth is None else np.ascontiguousarray(frame.depth[rows][:, cols])
    k = frame.intrinsics
    sx, sy = w / src_w, h / src_h
    intr = Intrinsics(w, h, k.fx * sx, k.fy * sy, k.cx * sx, k.cy * sy, k.depth_scale)
    return Frame(frame.stamp, color, intr, depth, frame.device_stamp, frame.frame_number)


class SlowObservationBuilder:
    """Builds o_slow from the control-rate history and the cameras named by the policy's requirements."""

    def __init__(self, history: SensorHistory, cameras: Mapping[str, Camera], req: PolicyRequirements,
                 context: Callable[[], Mapping[str, Any]] | None, stale_camera_s: float,
                 *, record_cameras: tuple[str, ...] = ()) -> None:
        """``record_cameras``: cameras read at each plan for the recording only (not shown to the policy)."""
        missing = [c for c in req.cameras if c not in cameras]
        if missing:
            raise ValueError(f"the policy needs cameras {missing}, the cell has {sorted(cameras)}")
        self.history = history
        self.cameras = {name: cameras[name] for name in req.cameras}
        self.record_only = {name: cameras[name] for name in record_cameras if name not in self.cameras}
        self.req = req
        self.context = context
        self.stale_camera_s = stale_camera_s
        self._frames: dict[str, deque[Frame]] = {c: deque(maxlen=max(1, req.image_history)) for c in req.cameras}
        self._raw_last: dict[str, Frame] = {}
        self.last_frames: dict[str, Frame] = {}

    def reset(self) -> None:
        for q in self._frames.values():
            q.clear()
        self._raw_last = {}
        self.last_frames = {}

    def build(self, now: float) -> SlowObservation | SafetyEvent:
        """The slow observation at ``now``, or a STALE_SENSOR event when a camera has no fresh frame."""
        stamps, joints, wrenches, grippers = self.history.window(self.req.history_steps, self.req.history_stride)
        self.last_frames = {}
        images: dict[str, list[Frame]] = {}
        for name, cam in self.cameras.items():
            frame = cam.read()
            if frame is None or now - frame.stamp > self.stale_camera_s:
                age = None if frame is None else now - frame.stamp
                return SafetyEvent(now, SafetyEventKind.STALE_SENSOR, Severity.STOP, f"camera/{name}",
                                   f"camera '{name}' has no frame newer than {self.stale_camera_s} s "
                                   f"(age {age})", {"age_s": age})
            self.last_frames[name] = frame
            frames = self._frames[name]
            if self._raw_last.get(name) is not frame:
                self._raw_last[name] = frame
                frames.append(resize_frame(frame, self.req.image_size))
            while len(frames) < frames.maxlen:  # start of an episode: repeat the first frame
                frames.appendleft(frames[0])
            images[name] = list(frames)
        for name, cam in self.record_only.items():
            frame = cam.read()
            if frame is not None:
                self.last_frames[name] = frame
        context = dict(self.context()) if self.context is not None else {}
        return SlowObservation(stamp=float(stamps[-1]), images=images, joint_history=joints,
                               wrench_history=wrenches, history_stamps=stamps,
                               gripper_history={k: v[:, 0] for k, v in grippers.items()}, context=context)


def check_plan(plan: Any, obs_stamp: float) -> str | None:
    """Why ``plan`` may not be used (not a Plan, wrong stamp, non-finite numeric payload), or None."""
    if not isinstance(plan, Plan):
        return f"planner returned {type(plan).__name__}, not a Plan"
    if not (isinstance(plan.stamp, int | float) and math.isfinite(plan.stamp)):
        return f"plan stamp {plan.stamp!r} is not a finite time"
    if plan.stamp > obs_stamp + 1e-9:
        return f"plan stamp {plan.stamp} is later than its observation ({obs_stamp})"
    payload = plan.payload
    if payload is not None and not isinstance(payload, Mapping | str):
        try:
            arr = np.asarray(payload, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is not None and not np.all(np.isfinite(arr)):
            return "plan payload contains NaN or inf"
    return None


@dataclass(frozen=True)
class PlanOutcome:
    """One planner call: the plan (None when it failed), its wall time, the event that explains a failure."""

    plan: Plan | None
    wall_s: float
    event: SafetyEvent | None = None


def call_planner(policy: Policy, slow: SlowObservation, now: float) -> PlanOutcome:
    """Call ``policy.plan``; exceptions and invalid plans become PLANNER_ERROR events (zero-order hold)."""
    t0 = time.perf_counter()
    try:
        plan = policy.plan(slow)
    except Exception as exc:
        wall = time.perf_counter() - t0
        return PlanOutcome(None, wall, SafetyEvent(now, SafetyEventKind.PLANNER_ERROR, Severity.WARNING,
                                                   "planner", f"planner raised {type(exc).__name__}: {exc}"))
    wall = time.perf_counter() - t0
    why = check_plan(plan, slow.stamp)
    if why is not None:
        return PlanOutcome(None, wall, SafetyEvent(now, SafetyEventKind.PLANNER_ERROR, Severity.WARNING,
                                                   "planner", f"plan refused: {why}"))
    return PlanOutcome(plan, wall)
