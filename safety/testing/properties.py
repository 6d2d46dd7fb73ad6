"""The shield's properties, one class each: how a case is drawn and how it is judged.

A property draws a case (plain data: states, nominals, parameters) from a :class:`Source` and checks it on a
reset shield, so a case is a pure function of its data: the same data fail the same way when replayed from a
counterexample file. ``check`` returns the case's smallest margin per limit (>= 0: held) and the first
failure, naming the limit. These are the single-tick properties; rollouts are in ``rollouts.py``.
"""

from __future__ import annotations

import abc
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpaftg_ctrl.safety.filter import FilterState
from dpaftg_ctrl.safety.testing.checks import (
    BRAKE_EPS,
    HARD_TOLERANCE,
    brake_violations,
    check_result,
    hard_row_violations,
)
from dpaftg_ctrl.safety.testing.counterexample import make_wrench
from dpaftg_ctrl.safety.testing.kit import ShieldKit
from dpaftg_ctrl.safety.testing.sampling import (
    Source,
    allowed_interval,
    chance,
    draw_joint_positions,
    draw_nominal,
    draw_previous,
    draw_state,
    draw_wrenches,
)
from dpaftg_ctrl.types import FastObservation, GripperState, JointState, SafetyEventKind, Severity

__all__ = [
    "Failure",
    "FallbackBrakes",
    "FaultsBrake",
    "FeasibleUnchanged",
    "HardRows",
    "Outcome",
    "Property",
    "ZeroStaysZero",
    "meets_general_rows",
]


@dataclass(frozen=True)
class Failure:
    limit: str
    message: str


@dataclass
class Outcome:
    margins: dict[str, float] = field(default_factory=dict)  # limit -> smallest margin of the case (its unit)
    failure: Failure | None = None
    vacuous: bool = False  # the case's precondition did not hold (a draw that found no start): nothing checked

    def fail(self, limit: str, message: str) -> Outcome:
        if self.failure is None:
            self.failure = Failure(limit, message)
        return self

    def margin(self, limit: str, value: float) -> None:
        self.margins[limit] = min(self.margins.get(limit, np.inf), float(value))


class Property(abc.ABC):
    """One promise of the shield, checked case by case."""

    name: str
    summary: str
    unit: str = "rad/s"  # of the margins it reports
    tolerance: float = 0.0  # a margin below -tolerance is a failure

    def not_applicable(self, kit: ShieldKit) -> str | None:
        """Why the property has nothing to check in this cell (None: it applies)."""
        return None

    @abc.abstractmethod
    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        """One case: JSON-able data (arrays, FilterStates, Wrenches, numbers, strings)."""

    @abc.abstractmethod
    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        """Run the case on the kit's (reset) shield and judge it."""


def _first(violations: list, outcome: Outcome) -> Outcome:
    if violations:
        worst = violations[0]
        outcome.fail(worst.limit, "; ".join(str(v) for v in violations[:3]))
    return outcome


def meets_general_rows(kit: ShieldKit, state: FilterState, x: np.ndarray, tol: float = 0.0) -> bool:
    """Whether ``x`` meets every general row of the cell at ``state`` (evaluated on the reference instance)."""
    for _, rows in kit.general_rows(state):
        gx = rows.A @ x[rows.columns]
        if not (np.all(gx >= rows.lo + tol) and np.all(gx <= rows.hi - tol)):
            return False
    return True


class HardRows(Property):
    name = "hard_rows"
    tolerance = HARD_TOLERANCE
    summary = ("every command meets every hard row (position with braking distance, velocity, acceleration, "
               "hard general rows) to 1e-6, recomputed independently; a braked one keeps the fallback's promise")

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        state = draw_state(kit, src, force=60.0)
        scale = 50.0 if chance(src, 0.05) else 1.5
        nominal = draw_nominal(kit, src, scale)
        if chance(src, 0.1):
            nominal = {n: np.zeros_like(v) for n, v in nominal.items()}
        return {"state": state, "nominal": nominal}

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        kit.reset()
        state = case["state"]
        res = kit.filter.filter(state, case["nominal"])
        out = Outcome()
        if not res.braking:
            _, margins = hard_row_violations(kit, state, res.command)
            for k, v in margins.items():
                out.margin(k, v)
        return _first(check_result(kit, state, res), out)


class FeasibleUnchanged(Property):
    name = "feasible_unchanged"
    summary = "a nominal that meets every row comes back unchanged, bit for bit, with no event"

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        for _ in range(50):  # a nominal inside the hard box that also meets every general row (most do)
            q, prev, nominal = {}, {}, {}
            for name, env in kit.joints.items():
                q[name] = draw_joint_positions(kit, src, name, "home")
                prev[name] = draw_previous(kit, src, name, q[name])
                plo, phi = allowed_interval(env, q[name], kit.dt)
                step = env.accel * kit.dt
                lo, hi = np.maximum(plo, prev[name] - step), np.minimum(phi, prev[name] + step)
                pad = 1e-9 * np.maximum(1.0, np.abs(hi - lo))  # rounding of the filter's own bounds
                nominal[name] = src.uniform(lo + pad, np.maximum(hi - pad, lo + pad))
            state = FilterState(0.0, q, prev, {})
            if meets_general_rows(kit, state, kit.join(nominal), tol=1e-9):
                return {"state": state, "nominal": nominal}
        return {"state": state, "nominal": nominal}  # none found: the check sees that and counts it vacuous

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        state, nominal = case["state"], case["nominal"]
        out = Outcome()
        if not meets_general_rows(kit, state, kit.join(nominal), tol=1e-9):
            out.vacuous = True  # the draw found no feasible nominal here: nothing to promise
            return out
        kit.reset()
        res = kit.filter.filter(state, nominal)
        if res.event is not None or res.braking:
            return out.fail("filter", f"a feasible nominal was braked: {res.event}")
        for name in kit.robot_names:
            diff = float(np.max(np.abs(res.command[name] - nominal[name])))
            out.margin(f"unchanged[{name}]", -diff)
            if not np.array_equal(res.command[name], nominal[name]):
                j = int(np.argmax(np.abs(res.command[name] - nominal[name])))
                return out.fail(", ".join(res.active) or "filter",
                                f"feasible nominal of {name} changed by up to {diff:.3g} rad/s (joint {j + 1}: "
                                f"{nominal[name][j]:+.9f} -> {res.command[name][j]:+.9f}; active: {res.active})")
        if res.modified:
            return out.fail("filter", "unchanged command reported as modified")
        return out


class FallbackBrakes(Property):
    name = "fallback_brakes"
    tolerance = BRAKE_EPS
    summary = ("the fallback never accelerates: per joint it decelerates or returns from a violated limit at most "
               "a dt / 2, within the velocity limit, for any state (beyond the limits, impossible previous "
               "commands) and whenever the filter brakes")

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        mode = ("beyond", "edge", "tolerance", "uniform")[src.integer(4)]
        return {"state": draw_state(kit, src, mode=mode, consistent=0.3), "nominal": draw_nominal(kit, src)}

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        kit.reset()
        state = case["state"]
        out = Outcome()
        violations, margin = brake_violations(kit, state, kit.filter.brake(state))
        out.margin("braking", margin)
        if violations:
            return _first(violations, out)
        kit.reset()
        res = kit.filter.filter(state, case["nominal"])
        if res.braking:
            violations, margin = brake_violations(kit, state, res.command)
            out.margin("braking", margin)
        return _first(violations, out)


class ZeroStaysZero(Property):
    name = "zero_stays_zero"
    tolerance = BRAKE_EPS  # for the violated bands; where zero meets every row the command must be exactly 0
    summary = ("a zero nominal from rest stays exactly zero wherever zero meets every row; where it does not (a "
               "violated soft band) the command leaves it at no more than the acceleration limit")

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        mode = ("edge", "uniform", "home")[src.integer(3)]
        q = {n: draw_joint_positions(kit, src, n, mode) for n in kit.robot_names}
        return {"q": q}

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        zero = {n: np.zeros(env.dof) for n, env in kit.joints.items()}
        state = FilterState(0.0, case["q"], zero, {})
        kit.reset()
        res = kit.filter.filter(state, zero)
        out = Outcome()
        feasible = meets_general_rows(kit, state, kit.join(zero))
        for name, env in kit.joints.items():
            cmd = res.command[name]
            speed = float(np.max(np.abs(cmd)))
            if feasible:
                out.margin(f"zero[{name}]", -speed)
                if res.event is not None or speed != 0.0:
                    return out.fail(", ".join(res.active) or "filter",
                                    f"zero nominal from rest became {cmd.tolist()} for {name} (event {res.event})")
            else:
                excess = np.abs(cmd) - env.accel * kit.dt
                out.margin(f"zero_band[{name}]", float(-excess.max()))
                if np.any(excess > BRAKE_EPS):
                    j = int(np.argmax(excess))
                    return out.fail(", ".join(res.active) or "filter",
                                    f"zero nominal from rest in a violated band: {name} joint {j + 1} moves at "
                                    f"{cmd[j]:+.6f} rad/s, beyond a dt = {env.accel[j] * kit.dt:.6f}")
        return out


# -- fault inputs ---------------------------------------------------------------------------------------------
FILTER_FAULTS = ("nominal_nan", "nominal_inf", "nominal_huge", "nominal_missing", "nominal_wrong_size", "prev_nan",
                 "prev_inf", "prev_wrong_size", "q_nan", "q_inf", "q_beyond", "stamp_nan")
SENSOR_FAULTS = ("wrench_nan", "wrench_inf", "wrench_stamp_nan")
MONITOR_FAULTS = ("stale_joints", "missing_joints", "stale_wrench")
EXPECTED = {"q_nan": (SafetyEventKind.NON_FINITE_INPUT, Severity.STOP),
            "q_inf": (SafetyEventKind.NON_FINITE_INPUT, Severity.STOP),
            "stamp_nan": (SafetyEventKind.NON_FINITE_INPUT, Severity.STOP),
            "q_beyond": (SafetyEventKind.BEYOND_LIMIT, Severity.WARNING)}


class FaultsBrake(Property):
    name = "faults_brake"
    tolerance = BRAKE_EPS
    summary = ("every fault input is braked with a typed event: NaN, inf, missing or wrong-size commands, "
               "states and wrenches, states beyond the limits (filter); stale or missing samples (monitor)")

    def kinds(self, kit: ShieldKit) -> tuple[str, ...]:
        if kit.sensors:
            return FILTER_FAULTS + SENSOR_FAULTS + MONITOR_FAULTS
        return FILTER_FAULTS + MONITOR_FAULTS[:2]

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        kinds = self.kinds(kit)
        kind = kinds[src.integer(len(kinds))]
        state = draw_state(kit, src, mode="home", consistent=1.0, stamp=1.0)
        q, prev = dict(state.q), dict(state.qd_prev)
        nominal = draw_nominal(kit, src, 1.0)
        wrenches = draw_wrenches(kit, src, 1.0) if kit.sensors else {}
        robot = kit.robot_names[src.integer(len(kit.robot_names))]
        j = src.integer(kit.joints[robot].dof)
        stamp, age = 1.0, 0.0
        bad = {"nan": np.nan, "inf": np.inf if chance(src, 0.5) else -np.inf}

        def corrupt(v: np.ndarray, how: str) -> np.ndarray:
            v = np.array(v, dtype=np.float64)
            v[j] = bad.get(how, 1e200)
            return v

        how = kind.rpartition("_")[2]
        if kind.startswith("nominal_") and how in ("nan", "inf", "huge"):
            nominal[robot] = corrupt(nominal[robot], how)
        elif kind == "nominal_missing":
            del nominal[robot]
        elif kind in ("nominal_wrong_size", "prev_wrong_size"):
            target = nominal if kind.startswith("nominal") else prev
            target[robot] = np.asarray(target[robot])[:-1]
        elif kind.startswith("prev_"):
            prev[robot] = corrupt(prev[robot], how)
        elif kind in ("q_nan", "q_inf"):
            q[robot] = corrupt(q[robot], how)
        elif kind == "q_beyond":  # out of range: past a limit (less the margin) by more than the tolerance
            env = kit.joints[robot]
            past = kit.cell.safety.limit_tolerance + float(src.uniform(1e-6, 0.2))
            v = np.array(q[robot])
            v[j] = env.upper[j] + past if chance(src, 0.5) else env.lower[j] - past
            q[robot] = v
        elif kind == "stamp_nan":
            stamp = float("nan")
        elif kind.startswith("wrench_"):
            sensor = kit.sensors[src.integer(len(kit.sensors))][0]
            w = wrenches[sensor]
            if kind == "wrench_stamp_nan":
                wrenches[sensor] = make_wrench(float("nan"), w.force, w.torque)
            else:
                force = np.array(w.force)
                force[j % 3] = bad[how]
                wrenches[sensor] = make_wrench(w.stamp, force, w.torque)
        else:  # monitor faults: a sample older than its staleness limit, or none
            s = kit.cell.safety
            limit = s.stale_force_s if kind == "stale_wrench" else s.stale_joint_s
            age = limit * float(src.uniform(1.0001, 20.0))
        return {"kind": kind, "robot": robot, "state": FilterState(stamp, q, prev, wrenches), "nominal": nominal,
                "age": age}

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        kind, state = case["kind"], case["state"]
        out = Outcome()
        kit.reset()
        if kind in MONITOR_FAULTS:
            return self._check_monitor(kit, case, out)
        with warnings.catch_warnings():  # 1e200 inputs overflow the filter's finiteness test, as intended
            warnings.simplefilter("ignore", RuntimeWarning)
            res = kit.filter.filter(state, case["nominal"])
        expected, severity = EXPECTED.get(kind, (SafetyEventKind.NON_FINITE_INPUT, Severity.WARNING))
        if not res.braking or res.event is None:
            return out.fail("filter", f"{kind} input was not braked (event {res.event}, command {res.command})")
        if res.event.kind is not expected or res.event.severity is not severity:
            return out.fail("filter", f"{kind} input braked with {res.event.kind.value}/{res.event.severity.name}, "
                                      f"expected {expected.value}/{severity.name}: {res.event.message}")
        violations, margin = brake_violations(kit, state, res.command)
        out.margin("braking", margin)
        return _first(violations, out)

    def _check_monitor(self, kit: ShieldKit, case: dict[str, Any], out: Outcome) -> Outcome:
        kind, state, robot = case["kind"], case["state"], case["robot"]
        t = 10.0
        joints = {n: JointState(t - (case["age"] if kind == "stale_joints" and n == robot else 0.0), state.q[n],
                                np.zeros(kit.joints[n].dof)) for n in kit.robot_names}
        if kind == "missing_joints":
            del joints[robot]
        wrenches = {}
        for i, (sensor, _, _) in enumerate(kit.sensors):
            w = state.wrenches.get(sensor)
            force = w.force if w is not None else np.zeros(3)
            wrenches[sensor] = make_wrench(t - (case["age"] if kind == "stale_wrench" and i == 0 else 0.0), force,
                                           np.zeros(3))
        grippers = {g.name: GripperState(t, 0.05) for g in kit.cell.grippers}
        device = kit.sensors[0][0] if kind == "stale_wrench" else robot
        zero = {n: np.zeros(kit.joints[n].dof) for n in kit.robot_names}
        events = kit.monitor.check(FastObservation(t, joints, wrenches, grippers), zero)
        stale = [e for e in events if e.kind is SafetyEventKind.STALE_SENSOR and e.data.get("device") == device]
        if not stale or any(e.severity is not Severity.STOP for e in stale):
            return out.fail("monitor", f"{kind} of '{device}' (age {case['age']:.4f} s) gave no STALE_SENSOR stop: "
                                       f"{[str(e) for e in events]}")
        return out
