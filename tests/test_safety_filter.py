"""Safety filter: API, hard limits on every output, unchanged feasible commands, rollouts into a limit and
into a stiff contact."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpaftg_ctrl.config.cell import load_cell_config
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.safety import FilterResult, FilterState, SafetyFilter
from dpaftg_ctrl.safety.limits import braking_velocity
from dpaftg_ctrl.safety.testing import ShieldKit, assert_holds, hard_row_violations
from dpaftg_ctrl.safety.testing.strategies import nominals, states
from dpaftg_ctrl.types import Wrench

CELL = load_cell_config("configs/cells/sim_pair.yaml")
NAMES = [r.name for r in CELL.robots]
HOME = {r.name: np.array(r.initial_q) for r in CELL.robots}


def with_safety(**changes) -> object:
    return CELL.model_copy(update={"safety": CELL.safety.model_copy(update=changes)})


def with_rate(hz: float) -> object:
    return CELL.model_copy(update={"rates": CELL.rates.model_copy(update={"control_hz": hz, "planner_hz": 5.0})})


@pytest.fixture(scope="module")
def daqp_filter() -> SafetyFilter:
    return SafetyFilter.from_config(CELL, backend="daqp")


def test_api_contract(shield_filter: SafetyFilter) -> None:
    f = shield_filter  # the dpaftg_shield plugin's: the sim cell (shield_cell in pyproject.toml), OSQP
    f.reset()
    assert f.robot_names == NAMES
    assert f.dofs == {"chisel_arm": 7, "gripper_arm": 7}
    assert f.dt == pytest.approx(1 / 60)
    state = FilterState(0.0, HOME, {n: np.zeros(7) for n in NAMES}, {})
    res = f.filter(state, {n: np.full(7, 0.05) for n in NAMES})
    assert isinstance(res, FilterResult)
    assert set(res.command) == set(NAMES)
    assert all(v.shape == (7,) and np.isfinite(v).all() for v in res.command.values())
    assert res.event is None and not res.braking
    assert res.solve_time_s >= 0.0 and res.total_time_s > 0.0
    assert isinstance(res.active, tuple)
    brake = f.brake(state)
    assert set(brake) == set(NAMES)


@settings(max_examples=2000)
@given(data=st.data())
def test_every_output_meets_every_hard_limit(shield: ShieldKit, data: st.DataObject) -> None:
    """States anywhere in the limits with a previous command the rows allowed there (so the acceleration rows
    never have to yield), nominals up to 3x the velocity limits, wrenches up to 50 N."""
    state = data.draw(states(shield, mode="uniform", consistent=1.0, force=50.0))
    res = shield.filter.filter(state, data.draw(nominals(shield, scale=3.0)))
    assert all(np.isfinite(v).all() for v in res.command.values())
    violations, _ = hard_row_violations(shield, state, res.command)
    assert not violations, "\n".join(map(str, violations))


def test_feasible_nominal_comes_back_unchanged(shield: ShieldKit) -> None:
    """Nominals inside the hard box that meet every general row (workspace boxes included) come back bit for
    bit (the kit's property, 1,000 cases)."""
    assert_holds(shield, "feasible_unchanged", cases=1000)


@pytest.mark.parametrize("hz", [60.0, 1000.0])
def test_rollout_from_full_speed_never_crosses_the_limit(hz: float) -> None:
    f = SafetyFilter.from_config(with_rate(hz).model_copy(
        update={"safety": CELL.safety.model_copy(update={"workspace": {}})}))
    joint = 3  # elbow
    name = "chisel_arm"
    upper = f.brakes[name].position.upper[joint]
    vmax = f.brakes[name].velocity.hi[joint]
    q = {n: HOME[n].copy() for n in NAMES}
    q[name][joint] = upper - 0.6
    prev = {n: np.zeros(7) for n in NAMES}
    prev[name][joint] = vmax
    ticks = int(2.0 * hz)
    highest = -np.inf
    for k in range(ticks):
        nominal = {n: np.zeros(7) for n in NAMES}
        nominal[name][joint] = vmax  # keep pushing at full speed
        res = f.filter(FilterState(k / hz, q, prev, {}), nominal)
        assert res.event is None, res.event
        prev = res.command
        q = {n: q[n] + prev[n] / hz for n in NAMES}
        highest = max(highest, q[name][joint])
    assert highest <= upper + 1e-9
    assert upper - q[name][joint] < 0.01  # it got there, and stopped
    assert abs(prev[name][joint]) < f.brakes[name].acceleration.accel[joint] / hz


def test_continuous_braking_bound_would_overshoot_and_the_discrete_one_does_not() -> None:
    a, dt = 10.0, 1 / 60
    for d0 in np.linspace(0.001, 0.5, 200):
        for bound in ("discrete", "continuous"):
            d, v, worst = d0, 0.0, 0.0
            for _ in range(400):
                limit = braking_velocity(np.array([d]), np.array([a]), dt)[0] if bound == "discrete" \
                    else np.sqrt(2 * a * max(d, 0.0))
                v = min(v + a * dt, max(limit, v - a * dt))  # as fast as allowed, never braking harder than a
                d -= v * dt
                worst = min(worst, d)
            if bound == "discrete":
                assert worst >= -1e-12
    # and the continuous bound does overshoot somewhere in that range
    d, v, worst = 0.3, 0.0, 0.0
    for _ in range(400):
        v = min(v + a * dt, max(np.sqrt(2 * a * max(d, 0.0)), v - a * dt))
        d -= v * dt
        worst = min(worst, d)
    assert worst < -1e-4


def test_braking_bound_is_recursively_feasible() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(1.0, 20.0, 10_000)
    dt = rng.choice([1 / 60, 1 / 500, 1 / 1000], 10_000)
    d = rng.uniform(0.0, 1.0, 10_000)
    v = braking_velocity(d, a, dt)
    nxt = braking_velocity(d - v * dt, a, dt)
    assert np.all(v - a * dt <= nxt + 1e-12)
    assert np.all(d - v * dt >= -1e-12)


def _push_rollout(f: SafetyFilter, stiffness: float, seconds: float, down_speed: float,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The chisel tip is pushed down into a stiff surface just below it; returns |F| and commands."""
    model = RobotModel(CELL.robot("chisel_arm").base_pose.matrix())
    q = {n: HOME[n].copy() for n in NAMES}
    model.update(q["chisel_arm"])
    surface = model.frame_position("chisel_tip")[2] - 0.01
    prev = {n: np.zeros(7) for n in NAMES}
    forces = []
    dt = f.dt
    for k in range(int(seconds / dt)):
        model.update(q["chisel_arm"])
        depth = surface - model.frame_position("chisel_tip")[2]
        force_world = np.array([0.0, 0.0, stiffness * max(depth, 0.0)])
        sensor_r = model.frame_pose("ft_sensor")[:3, :3]
        wrench = Wrench(k * dt, sensor_r.T @ force_world + rng.normal(0, 0.05, 3), np.zeros(3))
        forces.append(np.linalg.norm(force_world))
        jac = model.frame_jacobian("chisel_tip")[:3]
        push = np.linalg.pinv(jac) @ np.array([0.0, 0.0, -down_speed])
        res = f.filter(FilterState(k * dt, q, prev, {"chisel_ft": wrench}),
                       {"chisel_arm": push, "gripper_arm": np.zeros(7)})
        assert not res.braking, res.event
        prev = res.command
        q = {n: q[n] + prev[n] * dt for n in NAMES}
    return np.array(forces), prev["chisel_arm"]


@pytest.mark.parametrize("stiffness", [2000.0, 5000.0])
def test_pushing_into_a_stiff_contact_keeps_the_force_margin(daqp_filter: SafetyFilter, stiffness: float) -> None:
    f = daqp_filter
    f.reset()
    forces, _ = _push_rollout(f, stiffness, seconds=4.0, down_speed=0.05, rng=np.random.default_rng(1))
    f_max = CELL.safety.force_limit
    assert forces.max() <= f_max + 0.5  # the margin to F_max is kept (the slack row gives way < 0.5 N)
    assert forces[-30:].mean() > 0.8 * f_max  # and the barrier is not needlessly timid
    assert forces.max() < CELL.safety.force_abort


def test_retreat_from_contact_is_never_limited(daqp_filter: SafetyFilter) -> None:
    f = daqp_filter
    f.reset()
    model = RobotModel(CELL.robot("chisel_arm").base_pose.matrix())
    model.update(HOME["chisel_arm"])
    sensor_r = model.frame_pose("ft_sensor")[:3, :3]
    jac = model.frame_jacobian("chisel_tip")[:3]
    up = np.linalg.pinv(jac) @ np.array([0.0, 0.0, 0.02])
    prev = {"chisel_arm": up, "gripper_arm": np.zeros(7)}
    for force in (10.0, 30.0, 34.9):  # up to F_max, moving away is not touched
        wrench = Wrench(0.0, sensor_r.T @ np.array([0.0, 0.0, force]), np.zeros(3))
        f.reset()
        res = f.filter(FilterState(0.0, HOME, prev, {"chisel_ft": wrench}), prev)
        np.testing.assert_allclose(res.command["chisel_arm"], up, atol=1e-9)
    # above F_max the barrier demands a retreat at k (|F| - F_max): at least as fast away as the nominal
    f.reset()
    wrench = Wrench(0.0, sensor_r.T @ np.array([0.0, 0.0, 50.0]), np.zeros(3))
    res = f.filter(FilterState(0.0, HOME, prev, {"chisel_ft": wrench}), prev)
    rise = (jac @ res.command["chisel_arm"])[2]
    assert rise >= 0.02 - 1e-9
