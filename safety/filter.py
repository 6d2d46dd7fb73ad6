"""The safety filter: every joint-velocity command passes here before it is commanded.

``filter(state, nominal)`` never raises and never returns a non-finite or out-of-box command. Its steps:

1. Inputs: every q, previous command, nominal command and wrench must be there, of the right size and finite
   (a NaN must not reach a solver: solvers answer it with NaN marked "solved", or drop the row silently). A
   wrench stamped ahead of the tick (beyond ``future_stamp_tolerance_s``) is refused and counted: the force
   barrier keeps its last good sample.
2. Kinematics: each arm's model is updated once; the limits read tool poses and Jacobians from it.
3. Rows: the limits' rows are stacked. A state beyond a joint limit (more than ``limit_tolerance``) or an
   empty hard box (position, velocity and acceleration rows in conflict) brakes without solving.
4. A nominal command that already meets every row is returned unchanged, without a solve; one that only
   leaves the hard box is clipped onto it, also without a solve, when the clipped command meets every
   general row (with a separable cost and per-joint intervals that is the exact optimum).
5. Solve, then accept only a success status with finite values whose box rows, checked independently, hold
   to 1e-4; the residue is projected exactly (clipped) onto the box so every hard row holds to machine
   precision. Anything else brakes and resets the solver's warm start.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.config.safety import SafetyConfig
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.safety.backends import QPBackend, make_backend
from dpaftg_ctrl.safety.braking import ArmBrake
from dpaftg_ctrl.safety.context import ArmKinematics, TickContext
from dpaftg_ctrl.safety.limits import (
    ArmDistance,
    ContactForceBarrier,
    JointAccelerationLimit,
    JointPositionLimit,
    JointVelocityLimit,
    Limit,
    WorkspaceBox,
    build_user_limits,
    iiwa_capsules,
)
from dpaftg_ctrl.safety.qp import SafetyQP
from dpaftg_ctrl.safety.rows import VariableLayout
from dpaftg_ctrl.types import SafetyEvent, SafetyEventKind, Severity, Wrench

__all__ = ["FilterResult", "FilterState", "SafetyFilter"]

SOURCE = "safety_filter"
PROJECTION_TOLERANCE = 1e-4  # a solver answer further than this outside the hard box is rejected, not clipped
CHANGED = 1e-9  # |command - nominal| above this counts as modified
BOX_ROUNDING = 1e-9  # a hard box "empty" by less than this is a single point up to rounding


@dataclass(frozen=True)
class FilterState:
    """What the filter needs at one tick. ``qd_prev`` is the previous *filtered* command per robot;
    ``wrenches`` the newest sample per force sensor name, in the sensor frame."""

    stamp: float
    q: Mapping[str, np.ndarray]
    qd_prev: Mapping[str, np.ndarray]
    wrenches: Mapping[str, Wrench] = field(default_factory=dict)


@dataclass(frozen=True)
class FilterResult:
    command: dict[str, np.ndarray]
    modified: bool
    active: tuple[str, ...]
    event: SafetyEvent | None
    braking: bool
    solve_time_s: float  # the solver alone (0 when no solve was needed)
    total_time_s: float = 0.0  # the whole filter call
    soft_violation: float = 0.0  # largest violation of a softened row (m/s), 0 when all hold
    acceleration_relaxed: float = 0.0  # largest step beyond accel*dt taken to keep a position row (rad/s)
    refused_wrenches: tuple[str, ...] = ()  # sensors whose sample was stamped ahead of the tick (not used)


class _Fault(Exception):
    """Internal: leave the normal path and brake with this event."""

    def __init__(self, kind: SafetyEventKind, message: str, severity: Severity = Severity.WARNING,
                 **data: Any) -> None:
        super().__init__(message)
        self.kind, self.message, self.severity, self.data = kind, message, severity, data


class SafetyFilter:
    """The QP safety filter of a cell (see the module docstring and docs/safety.md).

    A new kind of limit is a :class:`~dpaftg_ctrl.safety.limits.UserLimit` subclass registered as an entry
    point and named in the cell's ``safety.limits`` (docs/safety-testing.md), or any
    :class:`~dpaftg_ctrl.safety.limits.Limit` passed in ``extra_limits``: the QP stacks its rows with the
    others (box rows are hard and checked exactly; general rows are soft unless ``soft = False``, in which
    case the independent check holds them to 1e-6 too).
    """

    state_type = FilterState  # what the runtime builds each tick (dpaftg_ctrl.runtime.shield.SafetyFilterLike)

    def __init__(self, config: SafetyConfig, robots: list[tuple[str, RobotModel, str]], control_hz: float,
                 force_sensors: list[tuple[str, str, str]] = (), *, backend: QPBackend | str | None = None,
                 extra_limits: Sequence[Limit] = ()) -> None:
        """``robots``: (name, model placed at its base, tool frame); ``force_sensors``: (name, robot, frame)."""
        self.config = config
        self.dt = 1.0 / float(control_hz)
        self.layout = VariableLayout(tuple(r[0] for r in robots), tuple(r[1].dof for r in robots))
        self.arms: dict[str, ArmKinematics] = {
            name: ArmKinematics(name, model, tool, self.layout.columns(name)) for name, model, tool in robots}
        self.limits: list[Limit] = []
        self.brakes: dict[str, ArmBrake] = {}
        for name, arm in self.arms.items():
            lim = arm.model.limits
            accel = np.broadcast_to(np.asarray(config.acceleration_limit, dtype=np.float64), (arm.dof,))
            pos = JointPositionLimit(name, arm.columns, lim.q_min, lim.q_max, margin=config.position_margin,
                                     accel=accel)
            vel = JointVelocityLimit(name, arm.columns, lim.qd_max, config.velocity_fraction)
            acc = JointAccelerationLimit(name, arm.columns, accel)
            self.limits += [pos, vel, acc]
            self.brakes[name] = ArmBrake(pos, vel, acc)
        for sensor, robot, frame in force_sensors:
            arm = self.arms[robot]
            self.limits.append(ContactForceBarrier(
                sensor, robot, arm.columns, sensor_frame_id=arm.model.frame_id(frame),
                force_limit=config.force_limit, gain=config.force_barrier_gain,
                activation=config.force_activation, cutoff_hz=config.force_filter_hz))
        for robot, box in config.workspace.items():
            if robot in self.arms:
                self.limits.append(WorkspaceBox(robot, self.arms[robot].columns, np.array(box.min),
                                                np.array(box.max), config.workspace_rate))
        names = list(self.arms)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                arm_a, arm_b = self.arms[a], self.arms[b]
                self.limits.append(ArmDistance(
                    arm_a, arm_b, iiwa_capsules(arm_a.tool_frame), iiwa_capsules(arm_b.tool_frame),
                    min_distance=config.min_arm_distance, rate=config.distance_rate,
                    accel=(self.brakes[a].acceleration.accel, self.brakes[b].acceleration.accel),
                    share=config.distance_braking, relax=config.acceleration_relax))
        self.limits += build_user_limits(config.limits, self.arms, config)  # the cell's own (safety.limits)
        self.limits += list(extra_limits)
        tol = config.limit_tolerance
        self._lower_tol = np.concatenate([b.position.lower for b in self.brakes.values()]) - tol
        self._upper_tol = np.concatenate([b.position.upper for b in self.brakes.values()]) + tol
        self._relax = config.acceleration_relax * self.dt * np.concatenate(
            [b.acceleration.accel for b in self.brakes.values()])
        self._build_qp(backend if backend is not None else config.backend)
        self._last = np.zeros(self.layout.size)
        self.future_wrenches: dict[str, int] = {}  # per sensor: samples refused as stamped ahead of the tick
        self._refused: tuple[str, ...] = ()

    def _build_qp(self, backend: QPBackend | str) -> None:
        weights = np.ones(self.layout.size)
        if self.config.command_weights is not None:
            weights = np.tile(np.asarray(self.config.command_weights, dtype=np.float64), len(self.arms))
        limit = self.config.solver_time_limit_s
        solver = make_backend(backend, time_limit_s=limit) if isinstance(backend, str) else backend
        self.qp = SafetyQP(self.layout.size, self.limits, weights, self.config.slack_penalty, solver)

    @classmethod
    def from_config(cls, cell: CellConfig, backend: QPBackend | str | None = None,
                    extra_limits: Sequence[Limit] = ()) -> SafetyFilter:
        """Both arms from the robot model at their base poses, their tool frames, the cell's F/T sensors,
        ``cell.safety`` limits, control period ``1 / cell.rates.control_hz``; ``backend`` overrides
        ``safety.backend``."""
        robots = [(r.name, r.robot_model(), r.tool_frame) for r in cell.robots]
        sensors = [(s.name, s.robot, s.frame) for s in cell.force_sensors]
        return cls(cell.safety, robots, cell.rates.control_hz, sensors, backend=backend, extra_limits=extra_limits)

    # -- public API -------------------------------------------------------------------------------
    @property
    def robot_names(self) -> list[str]:
        return list(self.layout.robot_names)

    @property
    def dofs(self) -> dict[str, int]:
        return dict(zip(self.layout.robot_names, self.layout.dofs, strict=True))

    @property
    def backend_name(self) -> str:
        return self.qp.backend.name

    def reset(self) -> None:
        """Forget the warm start, the force filters and the remembered last command."""
        self.qp.backend.reset()
        for lim in self.limits:
            lim.reset()
        self._last = np.zeros(self.layout.size)

    def filter(self, state: FilterState, nominal: Mapping[str, np.ndarray]) -> FilterResult:
        start = time.perf_counter()
        solve_time = 0.0
        self._refused = ()
        try:
            q, prev, wrenches = self._read_state(state)
            qn = self._gather(nominal, "nominal command")
            ctx = self._context(state, q, prev, wrenches)
            problem = self.qp.assemble(ctx, self._relax)
            gap = problem.box_gap()
            if 0.0 < gap <= BOX_ROUNDING:  # rounding of a box that is tight by construction: one point
                problem.close_rounding_gaps()
            elif gap > 0.0:
                raise _Fault(SafetyEventKind.INFEASIBLE, f"hard limits conflict (box empty by {gap:.3g} rad/s)",
                             gap=gap)
            gx = problem.G @ qn
            soft = 0.0
            modified = False
            if self.qp.satisfies(problem, qn, gx):  # (a NaN row fails every comparison: it never passes here)
                x = qn.copy()
            elif self.qp.satisfies(problem, clipped := np.minimum(np.maximum(qn, problem.lb), problem.ub),
                                   gx := problem.G @ clipped):
                # The cost is separable and the hard rows are per-joint intervals, so the clipped nominal is
                # the exact minimiser over the box; meeting every general row too, it is the QP's optimum.
                x = clipped
                modified = True
            else:
                if not problem.finite():  # defence in depth: inputs were checked, rows must be finite too
                    raise _Fault(SafetyEventKind.NON_FINITE_INPUT, "constraint rows are not finite")
                t0 = time.perf_counter()
                try:
                    outcome = self.qp.solve(problem, qn)
                except Exception as exc:  # a solver must never take the control loop down
                    self.qp.backend.reset()
                    raise _Fault(SafetyEventKind.SOLVER_FAILURE, f"{self.backend_name} raised: {exc!r}") from exc
                finally:
                    solve_time = time.perf_counter() - t0
                x = self._accept(outcome, problem)
                gx = problem.G @ x
                soft = self.qp.soft_violation(problem, gx)
                modified = bool(np.abs(x - qn).max() > CHANGED)
            self._last = x
            command = {name: x[arm.columns].copy() for name, arm in self.arms.items()}
            active = self.qp.active(problem, x, gx)
            relaxed = 0.0
            if problem.relaxed is not None:
                relaxed = float(problem.relaxed.max())
                active = (*active, "acceleration_relaxed")
            return FilterResult(command, modified, active, None, False, solve_time, time.perf_counter() - start,
                                soft, relaxed, self._refused)
        except _Fault as fault:
            return self._braking_result(state, fault, start, solve_time)
        except Exception as exc:  # a bug here must still end in a braking command, not in the control loop
            fault = _Fault(SafetyEventKind.SOLVER_FAILURE, f"internal error in the safety filter: {exc!r}")
            self.qp.backend.reset()
            return self._braking_result(state, fault, start, solve_time)

    def brake(self, state: FilterState) -> dict[str, np.ndarray]:
        """Braking command for ``state`` (decelerate within the acceleration limit, back inside the position
        limits); uses the filter's own last command where the state's previous command is missing or bad."""
        out: dict[str, np.ndarray] = {}
        for name, arm in self.arms.items():
            q = _finite_vector(state.q.get(name) if state.q is not None else None, arm.dof)
            prev = _finite_vector(state.qd_prev.get(name) if state.qd_prev is not None else None, arm.dof)
            if prev is None:
                prev = self._last[arm.columns]
            out[name] = self.brakes[name].command(q, prev, self.dt)
        self._last = self.layout.join(out)
        return out

    # -- steps --------------------------------------------------------------------------------------
    def _gather(self, values: Mapping[str, np.ndarray] | None, what: str) -> np.ndarray:
        try:
            out = np.concatenate([values[name] for name in self.arms])
            if out.dtype != np.float64:
                out = out.astype(np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise _Fault(SafetyEventKind.NON_FINITE_INPUT, f"{what} is missing or malformed: {exc!r}") from None
        if out.shape != (self.layout.size,):
            raise _Fault(SafetyEventKind.NON_FINITE_INPUT, f"{what} has {out.shape[0]} values, expected "
                         f"{self.dofs}")
        if not math.isfinite(out @ out):  # one NaN or inf (or an absurd 1e154) makes it non-finite
            bad = [name for name, arm in self.arms.items() if not np.isfinite(out[arm.columns]).all()]
            raise _Fault(SafetyEventKind.NON_FINITE_INPUT, f"{what} is not finite for {bad}", robots=bad)
        return out

    def _read_state(self, state: FilterState) -> tuple[np.ndarray, np.ndarray, Mapping[str, Wrench]]:
        if not _is_finite_number(state.stamp):
            raise _Fault(SafetyEventKind.NON_FINITE_INPUT, "state stamp is not finite", Severity.STOP)
        try:
            q = self._gather(state.q, "measured q")
        except _Fault as fault:
            fault.severity = Severity.STOP  # a bad joint measurement is a sensor fault
            raise
        prev = self._gather(state.qd_prev, "previous command")
        for sensor, wrench in (state.wrenches or {}).items():
            force = getattr(wrench, "force", None)
            if not (isinstance(force, np.ndarray) and force.shape == (3,) and math.isfinite(force.sum())
                    and _is_finite_number(wrench.stamp)):
                raise _Fault(SafetyEventKind.NON_FINITE_INPUT, f"wrench of '{sensor}' is not finite",
                             sensor=sensor)
        if ((q < self._lower_tol) | (q > self._upper_tol)).any():
            beyond = (q < self._lower_tol) | (q > self._upper_tol)
            where = {name: [int(j) for j in np.flatnonzero(beyond[arm.columns])]
                     for name, arm in self.arms.items() if beyond[arm.columns].any()}
            raise _Fault(SafetyEventKind.BEYOND_LIMIT, f"joints beyond their limits (less the margin): {where}",
                         joints=where)
        return q, prev, self._current_wrenches(state)

    def _current_wrenches(self, state: FilterState) -> Mapping[str, Wrench]:
        """The wrenches not stamped ahead of the tick (beyond ``future_stamp_tolerance_s``). A future stamp
        would freeze the force barrier: its low-pass takes no sample older than the newest it has seen, so
        every real sample after it would be ignored until the clock caught up. Refused ones are counted."""
        wrenches = state.wrenches or {}
        latest = float(state.stamp) + self.config.future_stamp_tolerance_s
        if all(w.stamp <= latest for w in wrenches.values()):
            return wrenches
        refused = tuple(name for name, w in wrenches.items() if w.stamp > latest)
        for name in refused:
            self.future_wrenches[name] = self.future_wrenches.get(name, 0) + 1
        self._refused = refused
        return {name: w for name, w in wrenches.items() if name not in refused}

    def _context(self, state: FilterState, q: np.ndarray, prev: np.ndarray,
                 wrenches: Mapping[str, Wrench]) -> TickContext:
        for arm in self.arms.values():
            arm.update(q[arm.columns])
        return TickContext(float(state.stamp), self.dt, self.arms, prev, wrenches)

    def _accept(self, outcome: Any, problem: Any) -> np.ndarray:
        if not outcome.ok or outcome.x is None:
            self.qp.backend.reset()
            raise _Fault(SafetyEventKind.SOLVER_FAILURE, f"{self.backend_name}: {outcome.status}",
                         status=outcome.status)
        x = outcome.x
        if x.shape != (self.layout.size,) or not np.isfinite(x).all():
            self.qp.backend.reset()
            raise _Fault(SafetyEventKind.SOLVER_FAILURE, f"{self.backend_name} returned a non-finite answer")
        clipped = np.minimum(np.maximum(x, problem.lb), problem.ub)
        off = float(np.abs(clipped - x).max())
        if off > PROJECTION_TOLERANCE:
            self.qp.backend.reset()
            raise _Fault(SafetyEventKind.CONSTRAINT_CHECK_FAILED,
                         f"{self.backend_name} answer is {off:.3g} rad/s outside the hard limits", violation=off)
        hard = self.qp.hard_general_violation(problem, problem.G @ clipped) if self.qp.has_hard_general else 0.0
        if hard > 1e-6:
            self.qp.backend.reset()
            raise _Fault(SafetyEventKind.CONSTRAINT_CHECK_FAILED,
                         f"{self.backend_name} answer violates hard rows by {hard:.3g}", violation=hard)
        return clipped

    def _braking_result(self, state: FilterState, fault: _Fault, start: float, solve_time: float) -> FilterResult:
        try:
            command = self.brake(state)
        except Exception:  # even a malformed state gets a command: decelerate from the last one
            step = np.concatenate([b.acceleration.accel for b in self.brakes.values()]) * self.dt
            x = self._last - np.clip(self._last, -step, step)
            self._last = x
            command = self.layout.split(x)
        event = SafetyEvent(float(state.stamp) if _is_finite_number(state.stamp) else 0.0, fault.kind,
                            fault.severity, SOURCE, fault.message, fault.data)
        return FilterResult(command, True, ("braking",), event, True, solve_time, time.perf_counter() - start)


def _finite_vector(value: Any, size: int) -> np.ndarray | None:
    if value is None:
        return None
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return v if v.shape == (size,) and np.all(np.isfinite(v)) else None


def _is_finite_number(value: Any) -> bool:
    try:
        return math.isfinite(value)
    except (TypeError, ValueError):
        return False
