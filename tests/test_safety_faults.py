"""Safety filter faults: every bad input or solver failure ends in a braking command plus a typed event,
never an exception and never a non-finite or too-fast command."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.safety import FilterState, SafetyFilter
from dpaftg_ctrl.safety.backends import DaqpBackend, QPData, SolveOutcome
from dpaftg_ctrl.safety.limits import ContactForceBarrier, Limit
from dpaftg_ctrl.safety.rows import Rows
from dpaftg_ctrl.safety.testing import assert_brakes
from dpaftg_ctrl.safety.testing.plugin import kit_for
from dpaftg_ctrl.types import SafetyEventKind, Severity, Wrench

KIT = kit_for("configs/cells/sim_pair.yaml")  # the plugin's (shared with its `shield` fixture)
CELL = KIT.cell
NAMES = [r.name for r in CELL.robots]
HOME = {r.name: np.array(r.initial_q) for r in CELL.robots}
PREV = {"chisel_arm": np.full(7, 0.3), "gripper_arm": np.full(7, -0.2)}


@pytest.fixture
def f() -> SafetyFilter:
    return SafetyFilter.from_config(CELL)


def state(q=None, prev=None, wrenches=None, stamp: float = 1.0) -> FilterState:
    return FilterState(stamp, q if q is not None else HOME, prev if prev is not None else PREV, wrenches or {})


def assert_braking(f: SafetyFilter, res, prev: dict, kind: SafetyEventKind) -> None:
    """Braked with a ``kind`` event, and the kit's fallback promise (finite, within the velocity limit, a step of
    at most a dt from ``prev``, decelerating: the states here are inside the limits)."""
    assert res.braking and res.modified
    assert res.event is not None and res.event.kind is kind, res.event
    assert res.event.source == "safety_filter"
    assert_brakes(KIT, FilterState(1.0, HOME, prev), res.command)
    for name in NAMES:
        assert np.all(np.abs(res.command[name]) <= np.abs(prev[name]) + 1e-12)  # decelerating


def nominal(value: float = 0.1) -> dict:
    return {n: np.full(7, value) for n in NAMES}


def test_nan_nominal_brakes(f: SafetyFilter) -> None:
    bad = nominal()
    bad["gripper_arm"][2] = np.nan
    res = f.filter(state(), bad)
    assert_braking(f, res, PREV, SafetyEventKind.NON_FINITE_INPUT)
    assert res.event.severity is Severity.WARNING
    assert "gripper_arm" in res.event.message


def test_inf_nominal_and_missing_robot_brake(f: SafetyFilter) -> None:
    res = f.filter(state(), {"chisel_arm": np.full(7, np.inf), "gripper_arm": np.zeros(7)})
    assert_braking(f, res, PREV, SafetyEventKind.NON_FINITE_INPUT)
    res = f.filter(state(), {"chisel_arm": np.zeros(7)})
    assert_braking(f, res, PREV, SafetyEventKind.NON_FINITE_INPUT)
    res = f.filter(state(), {"chisel_arm": np.zeros(6), "gripper_arm": np.zeros(7)})
    assert_braking(f, res, PREV, SafetyEventKind.NON_FINITE_INPUT)


def test_nan_state_brakes_and_stops(f: SafetyFilter) -> None:
    q = {n: v.copy() for n, v in HOME.items()}
    q["chisel_arm"][4] = np.nan
    res = f.filter(state(q=q), nominal())
    assert_braking(f, res, PREV, SafetyEventKind.NON_FINITE_INPUT)
    assert res.event.severity is Severity.STOP


def test_bad_previous_command_falls_back_to_the_filters_own(f: SafetyFilter) -> None:
    first = f.filter(state(), {n: PREV[n] for n in NAMES})  # feasible: remembered as the last command
    assert not first.braking
    prev = {n: v.copy() for n, v in PREV.items()}
    prev["chisel_arm"][0] = np.nan
    res = f.filter(state(prev=prev), nominal())
    assert_braking(f, res, first.command, SafetyEventKind.NON_FINITE_INPUT)


def test_nan_wrench_brakes(f: SafetyFilter) -> None:
    w = Wrench(1.0, np.zeros(3), np.zeros(3))
    object.__setattr__(w, "force", np.array([np.nan, 0.0, 0.0]))  # a corrupt sample that bypassed validation
    res = f.filter(state(wrenches={"chisel_ft": w}), nominal())
    assert_braking(f, res, PREV, SafetyEventKind.NON_FINITE_INPUT)


def test_infeasible_limits_brake() -> None:
    # Full speed toward the elbow limit with no room left to stop: position and acceleration rows conflict.
    f = SafetyFilter.from_config(CELL)
    q = {n: v.copy() for n, v in HOME.items()}
    upper = f.brakes["chisel_arm"].position.upper[3]
    q["chisel_arm"][3] = upper - 0.005
    prev = {n: np.zeros(7) for n in NAMES}
    prev["chisel_arm"][3] = f.brakes["chisel_arm"].velocity.hi[3]
    res = f.filter(state(q=q, prev=prev), nominal(0.0))
    assert_braking(f, res, prev, SafetyEventKind.INFEASIBLE)
    assert res.event.data["gap"] > 0


def test_state_beyond_a_limit_brakes_back_inside(f: SafetyFilter) -> None:
    q = {n: v.copy() for n, v in HOME.items()}
    upper = f.brakes["chisel_arm"].position.upper[1]
    q["chisel_arm"][1] = upper + 0.03  # past the margin, inside the hard limit
    prev = {n: np.zeros(7) for n in NAMES}
    res = f.filter(state(q=q, prev=prev), nominal(0.5))
    assert res.braking and res.event.kind is SafetyEventKind.BEYOND_LIMIT
    assert res.event.data["joints"] == {"chisel_arm": [1]}
    assert res.command["chisel_arm"][1] < 0.0  # moving back inside
    assert abs(res.command["chisel_arm"][1]) <= f.brakes["chisel_arm"].acceleration.accel[1] * f.dt + 1e-12
    np.testing.assert_allclose(res.command["gripper_arm"], 0.0)


class RaisingBackend(DaqpBackend):
    name = "raising"

    def __init__(self) -> None:
        self.resets = 0

    def solve(self, data: QPData) -> SolveOutcome:
        raise RuntimeError("injected solver fault")

    def reset(self) -> None:
        self.resets += 1


class LyingBackend(DaqpBackend):
    """Reports success with a NaN answer, then with an answer far outside the box."""

    name = "lying"

    def __init__(self, answer: float) -> None:
        self.answer = answer

    def solve(self, data: QPData) -> SolveOutcome:
        return SolveOutcome(np.full(data.c.shape, self.answer), True, "solved")


def needs_solve() -> dict:
    """A wrench above F_max: the force row demands a retreat that no clipped command gives, so a solve runs."""
    return {"chisel_ft": Wrench(1.0, np.array([0.0, 0.0, 45.0]), np.zeros(3))}


def test_solver_exception_brakes_and_resets_the_warm_start() -> None:
    backend = RaisingBackend()
    f = SafetyFilter.from_config(CELL, backend=backend)
    res = f.filter(state(wrenches=needs_solve()), nominal(0.0))
    assert_braking(f, res, PREV, SafetyEventKind.SOLVER_FAILURE)
    assert "injected solver fault" in res.event.message
    assert backend.resets >= 1


@pytest.mark.parametrize(("answer", "kind"), [(np.nan, SafetyEventKind.SOLVER_FAILURE),
                                              (5.0, SafetyEventKind.CONSTRAINT_CHECK_FAILED)])
def test_a_lying_solver_is_caught_by_the_independent_check(answer: float, kind: SafetyEventKind) -> None:
    f = SafetyFilter.from_config(CELL, backend=LyingBackend(answer))
    res = f.filter(state(wrenches=needs_solve()), nominal(0.0))
    assert_braking(f, res, PREV, kind)


def test_osqp_stays_healthy_after_bad_inputs(f: SafetyFilter) -> None:
    good = nominal(0.0)
    before = f.filter(state(wrenches=needs_solve()), good)
    assert not before.braking and before.solve_time_s > 0
    for _ in range(3):
        f.filter(state(), {n: np.full(7, np.nan) for n in NAMES})
    after = f.filter(state(wrenches=needs_solve()), good)
    assert not after.braking
    for name in NAMES:
        np.testing.assert_allclose(after.command[name], before.command[name], atol=1e-6)


def test_malformed_state_still_gets_a_command(f: SafetyFilter) -> None:
    res = f.filter(FilterState(float("nan"), None, None, None), nominal())  # type: ignore[arg-type]
    assert res.braking and res.event is not None
    assert all(np.isfinite(v).all() for v in res.command.values())


def test_unknown_backend_is_refused_clearly() -> None:
    with pytest.raises(ValueError, match="not available"):
        SafetyFilter.from_config(CELL, backend="no_such_solver")


def test_a_future_stamped_wrench_is_refused_and_counted_instead_of_freezing_the_force_barrier(f) -> None:
    barrier = next(lim for lim in f.limits if isinstance(lim, ContactForceBarrier))
    push = {n: np.zeros(7) for n in NAMES}

    def tick(t: float, stamp: float, fz: float):
        wrench = Wrench(stamp, np.array([0.0, 0.0, fz]), np.zeros(3))
        return f.filter(FilterState(t, HOME, push, {"chisel_ft": wrench}), push)

    assert tick(1.0, 1.0, 10.0).refused_wrenches == ()
    res = tick(1.02, 1e6, 10.0)  # a sample stamped 1e6 s ahead of the clock
    assert res.refused_wrenches == ("chisel_ft",) and not res.braking and f.future_wrenches == {"chisel_ft": 1}
    assert barrier.filter.stamp == 1.0  # the barrier kept its last good sample
    before = barrier.force_norm
    tick(1.04, 1.04, 45.0)  # the next real sample still moves the barrier: it is not frozen
    assert barrier.force_norm > before + 5.0 and barrier.filter.stamp == 1.04
    tol = CELL.safety.future_stamp_tolerance_s
    assert tick(1.06, 1.06 + 0.5 * tol, 45.0).refused_wrenches == ()  # within the tolerance: used
    assert f.future_wrenches == {"chisel_ft": 1}


class InvertedRows(Limit):
    """A hard general row with lo > hi on request: OSQP refuses the data update (exit flag 1)."""

    name, soft, is_box, count, columns = "inverted", False, False, 1, slice(0, 7)
    broken = False

    def rows(self, ctx) -> Rows:
        lo, hi = (1.0, -1.0) if self.broken else (-1e20, 1e20)
        return Rows(self.name, self.columns, np.array([lo]), np.array([hi]), A=np.ones((1, 7)))


def test_a_failed_osqp_update_brakes_with_an_event_and_the_next_tick_solves() -> None:
    rows = InvertedRows()
    f = SafetyFilter.from_config(CELL, backend="osqp", extra_limits=[rows])
    good = f.filter(state(wrenches=needs_solve()), nominal(0.0))
    assert not good.braking and good.solve_time_s > 0
    rows.broken = True
    res = f.filter(state(wrenches=needs_solve()), nominal(0.0))
    assert_braking(f, res, PREV, SafetyEventKind.SOLVER_FAILURE)
    assert "update_data_vec failed" in res.event.message
    rows.broken = False
    after = f.filter(state(wrenches=needs_solve()), nominal(0.0))  # the solver was rebuilt, not left half-updated
    assert not after.braking
    for name in NAMES:
        np.testing.assert_allclose(after.command[name], good.command[name], atol=1e-6)
