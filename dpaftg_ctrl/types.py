"""Core data types shared by drivers, safety, policies and the runtime.

Conventions (everywhere in dpaftg):
- SI units: metres, radians, seconds, newtons, newton-metres.
- ``stamp`` is the host time at which a sample was received, on the cell's :class:`~dpaftg_ctrl.clock.Clock`
  (simulated time in simulation). ``device_stamp`` is the device's own time stamp where it has one.
- Numeric arrays are float64 numpy arrays, validated for shape and finiteness at construction. Images are
  uint8 (colour) and uint16 (depth, in device units; multiply by ``Intrinsics.depth_scale`` for metres).
- Samples are immutable: their arrays are made read-only, so that a sample handed to several consumers
  cannot be changed under them.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "Action",
    "FastObservation",
    "Frame",
    "GripperCommand",
    "GripperState",
    "Intrinsics",
    "JointState",
    "SafetyEvent",
    "SafetyEventKind",
    "Severity",
    "SlowObservation",
    "Wrench",
    "as_vector",
]


def as_vector(value: Any, name: str, size: int | None = None, *, finite: bool = True) -> np.ndarray:
    """Return ``value`` as a read-only float64 vector, checking its length and finiteness.

    Raises ``ValueError`` with the field name on a wrong shape or a non-finite entry.
    """
    arr = np.array(value, dtype=np.float64)  # copy: the caller's buffer may change later
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if size is not None and arr.shape[0] != size:
        raise ValueError(f"{name}: expected {size} values, got {arr.shape[0]}")
    if finite and not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or inf: {arr}")
    arr.flags.writeable = False
    return arr


def _check_stamp(stamp: float, name: str = "stamp") -> float:
    stamp = float(stamp)
    if not np.isfinite(stamp):
        raise ValueError(f"{name}: not finite: {stamp}")
    return stamp


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint state of one arm.

    ``tau`` is the measured joint torque (N m) where the robot reports it, else None.
    """

    stamp: float
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray | None = None
    device_stamp: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp", _check_stamp(self.stamp))
        q = as_vector(self.q, "JointState.q")
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "qd", as_vector(self.qd, "JointState.qd", q.shape[0]))
        if self.tau is not None:
            object.__setattr__(self, "tau", as_vector(self.tau, "JointState.tau", q.shape[0]))

    @property
    def dof(self) -> int:
        return int(self.q.shape[0])


@dataclass(frozen=True, slots=True)
class Wrench:
    """Force (N) and torque (N m) measured by a force/torque sensor, expressed in ``frame``.

    The sign convention is the force the environment exerts on the tool.
    """

    stamp: float
    force: np.ndarray
    torque: np.ndarray
    frame: str = "sensor"
    device_stamp: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp", _check_stamp(self.stamp))
        object.__setattr__(self, "force", as_vector(self.force, "Wrench.force", 3))
        object.__setattr__(self, "torque", as_vector(self.torque, "Wrench.torque", 3))

    def as_vector(self) -> np.ndarray:
        """[fx, fy, fz, tx, ty, tz]."""
        return np.concatenate([self.force, self.torque])

    @property
    def force_norm(self) -> float:
        return float(np.linalg.norm(self.force))

    @classmethod
    def from_vector(cls, stamp: float, vec: Any, frame: str = "sensor",
                    device_stamp: float | None = None) -> Wrench:
        v = as_vector(vec, "Wrench vector", 6)
        return cls(stamp, v[:3], v[3:], frame, device_stamp)


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics of a colour (and aligned depth) image, in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 0.001  # metres per depth unit

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"Intrinsics: image size must be positive, got {self.width}x{self.height}")
        for key in ("fx", "fy", "cx", "cy", "depth_scale"):
            if not np.isfinite(getattr(self, key)):
                raise ValueError(f"Intrinsics.{key}: not finite")
        if self.fx <= 0 or self.fy <= 0 or self.depth_scale <= 0:
            raise ValueError("Intrinsics: fx, fy and depth_scale must be positive")


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame: colour (H, W, 3) uint8 RGB, optional depth (H, W) uint16.

    ``device_stamp`` is the camera's time stamp (seconds; global time domain where the device offers one),
    ``stamp`` the host receive time on the cell clock.
    """

    stamp: float
    color: np.ndarray
    intrinsics: Intrinsics
    depth: np.ndarray | None = None
    device_stamp: float | None = None
    frame_number: int = -1

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp", _check_stamp(self.stamp))
        color = np.asarray(self.color)
        if color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
            raise ValueError(f"Frame.color: expected (H, W, 3) uint8, got {color.shape} {color.dtype}")
        h, w = color.shape[:2]
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(f"Frame.color: size {w}x{h} differs from intrinsics "
                             f"{self.intrinsics.width}x{self.intrinsics.height}")
        if self.depth is not None:
            depth = np.asarray(self.depth)
            if depth.shape != (h, w) or depth.dtype != np.uint16:
                raise ValueError(f"Frame.depth: expected ({h}, {w}) uint16, got {depth.shape} {depth.dtype}")

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.color.shape[0]), int(self.color.shape[1]))


@dataclass(frozen=True, slots=True)
class GripperState:
    """Measured state of a parallel gripper: opening width (m), its rate (m/s), grip force estimate (N)."""

    stamp: float
    width: float
    velocity: float = 0.0
    force: float = 0.0
    grasped: bool = False
    device_stamp: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp", _check_stamp(self.stamp))
        for key in ("width", "velocity", "force"):
            val = float(getattr(self, key))
            if not np.isfinite(val):
                raise ValueError(f"GripperState.{key}: not finite")
            object.__setattr__(self, key, val)


@dataclass(frozen=True, slots=True)
class GripperCommand:
    """Target opening width (m) with a force limit (N) for the closing motion."""

    width: float
    max_force: float = 40.0

    def __post_init__(self) -> None:
        for key in ("width", "max_force"):
            val = float(getattr(self, key))
            if not np.isfinite(val):
                raise ValueError(f"GripperCommand.{key}: not finite")
            object.__setattr__(self, key, val)
        if self.width < 0 or self.max_force < 0:
            raise ValueError("GripperCommand: width and max_force must be >= 0")


@dataclass(frozen=True, slots=True)
class Action:
    """One control-rate action: joint velocities (rad/s) per robot name, a command per gripper name.

    The paper's action a_t = [qdot_chisel, qdot_gripper] is ``to_vector`` in the cell's robot order.
    """

    joint_velocities: Mapping[str, np.ndarray]
    gripper: Mapping[str, GripperCommand] = field(default_factory=dict)

    def __post_init__(self) -> None:
        checked = {name: as_vector(v, f"Action.joint_velocities[{name}]")
                   for name, v in self.joint_velocities.items()}
        object.__setattr__(self, "joint_velocities", checked)
        object.__setattr__(self, "gripper", dict(self.gripper))

    def to_vector(self, robot_order: list[str]) -> np.ndarray:
        return np.concatenate([self.joint_velocities[name] for name in robot_order])

    @classmethod
    def from_vector(cls, vec: np.ndarray, robot_order: list[str], dofs: list[int],
                    gripper: Mapping[str, GripperCommand] | None = None) -> Action:
        vec = np.asarray(vec, dtype=np.float64)
        if vec.shape != (sum(dofs),):
            raise ValueError(f"Action.from_vector: expected {sum(dofs)} values, got {vec.shape}")
        out, i = {}, 0
        for name, n in zip(robot_order, dofs, strict=True):
            out[name] = vec[i:i + n]
            i += n
        return cls(out, gripper or {})

    @classmethod
    def zeros(cls, dofs: Mapping[str, int], gripper: Mapping[str, GripperCommand] | None = None) -> Action:
        return cls({name: np.zeros(n) for name, n in dofs.items()}, gripper or {})


@dataclass(frozen=True, slots=True)
class FastObservation:
    """o_fast_t = {q_t, qdot_t, F_t}: the newest sample of each device at control time ``stamp``."""

    stamp: float
    joints: Mapping[str, JointState]
    wrenches: Mapping[str, Wrench]
    grippers: Mapping[str, GripperState] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class SlowObservation:
    """o_slow_k = {I, q, F} over a history window T_h, oldest first.

    ``images[camera]`` is a list of frames, ``joint_history[robot]`` a (T_h, dof) array of q,
    ``wrench_history[sensor]`` a (T_h, 6) array; ``history_stamps`` the (T_h,) control times of the rows.
    ``context`` holds what a human demonstrator also knows (the workpiece's geometry and nominal pose); a
    learned policy ignores it, the scripted expert uses it. Hidden task parameters never appear here.
    """

    stamp: float
    images: Mapping[str, list[Frame]]
    joint_history: Mapping[str, np.ndarray]
    wrench_history: Mapping[str, np.ndarray]
    history_stamps: np.ndarray
    gripper_history: Mapping[str, np.ndarray] = field(default_factory=dict)
    context: Mapping[str, Any] = field(default_factory=dict)


class Severity(enum.IntEnum):
    INFO = 0
    WARNING = 1
    STOP = 2  # the cell was (or must be) brought to a controlled stop


class SafetyEventKind(enum.Enum):
    # safety filter
    NON_FINITE_INPUT = "non_finite_input"
    INFEASIBLE = "infeasible"
    SOLVER_FAILURE = "solver_failure"
    CONSTRAINT_CHECK_FAILED = "constraint_check_failed"
    BEYOND_LIMIT = "beyond_limit"
    # safety monitor
    FORCE_ABORT = "force_abort"
    JOINT_LIMIT = "joint_limit"
    TRACKING_ERROR = "tracking_error"
    STALE_SENSOR = "stale_sensor"
    WORKSPACE = "workspace"
    # runtime
    PLAN_TIMEOUT = "plan_timeout"
    PLANNER_ERROR = "planner_error"
    POLICY_ERROR = "policy_error"
    ESTOP = "estop"
    DEVICE_FAULT = "device_fault"
    OVERRUN = "overrun"


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    """Something the safety layer did or saw, with enough detail to log and to act on."""

    stamp: float
    kind: SafetyEventKind
    severity: Severity
    source: str
    message: str
    data: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"stamp": self.stamp, "kind": self.kind.value, "severity": self.severity.name,
                "source": self.source, "message": self.message, "data": dict(self.data)}
