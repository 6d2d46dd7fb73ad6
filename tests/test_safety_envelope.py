"""The shield is safe for every configuration it accepts, not only for every state: property tests draw cell
configurations (rates, acceleration and velocity limits, margins, tolerances, backends) as well as states,
including states beyond the limits and previous commands the limits would not have allowed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dpaftg_ctrl.config import ConfigError, parse_cell_config
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.safety import FilterState, SafetyFilter
from dpaftg_ctrl.safety.braking import ArmBrake
from dpaftg_ctrl.safety.limits import JointAccelerationLimit, JointPositionLimit, JointVelocityLimit

SIM = Path("configs/cells/sim_pair.yaml").read_text()
BASE = yaml.safe_load(SIM)
HOME = np.array([0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0])
MODEL = RobotModel()
RATES = [10.0, 20.0, 30.0, 60.0, 120.0, 250.0, 500.0, 1000.0]
STATES = 100
EPS = 1e-9


@st.composite
def safety_settings(draw: st.DrawFn) -> dict:
    per_joint = draw(st.booleans())
    accel = (draw(st.lists(st.floats(0.1, 20.0), min_size=7, max_size=7)) if per_joint
             else draw(st.floats(0.1, 20.0)))
    return {
        "backend": draw(st.sampled_from(["osqp", "daqp", "quadprog"])),
        "velocity_fraction": draw(st.floats(0.05, 1.0)),
        "acceleration_limit": accel,
        "position_margin": draw(st.floats(0.0, 0.5)),
        "limit_tolerance": draw(st.floats(0.0, 0.05)),
        "acceleration_relax": draw(st.floats(0.0, 1.0)),
        "min_arm_distance": draw(st.floats(0.01, 0.5)),
        "force_limit": 35.0, "force_abort": 60.0,
        "workspace": BASE["safety"]["workspace"] if draw(st.booleans()) else {},
    }


def accepted_cell(hz: float, safety: dict):
    """The drawn settings as a cell file; None where the loader refuses them (then they never run)."""
    data = {**BASE, "rates": {"control_hz": hz, "planner_hz": 5.0}, "safety": safety,
            "simulation": {**BASE["simulation"], "physics_hz": hz * math.ceil(1000.0 / hz)}}
    try:
        return parse_cell_config(yaml.safe_dump(data), "drawn.yaml")
    except ConfigError:
        return None


def _limits(f: SafetyFilter, name: str) -> tuple[np.ndarray, ...]:
    b = f.brakes[name]
    return b.position.lower, b.position.upper, b.velocity.hi, b.acceleration.accel


def _check_brake(q: np.ndarray, prev: np.ndarray, cmd: np.ndarray, *, lower: np.ndarray, upper: np.ndarray,
                 accel: np.ndarray, dt: float) -> None:
    """Per joint: decelerating (same sign as the previous command, no faster), or the return from a violated
    limit, inward and no faster than a dt / 2."""
    decel = (np.abs(cmd) <= np.abs(prev) + EPS) & (cmd * prev >= -EPS)
    ret_up = (q > upper) & (cmd <= 0) & (-cmd <= accel * dt / 2 + EPS)
    ret_down = (q < lower) & (cmd >= 0) & (cmd <= accel * dt / 2 + EPS)
    ok = decel | ret_up | ret_down
    assert ok.all(), (np.flatnonzero(~ok), q, prev, cmd)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(hz=st.sampled_from(RATES), safety=safety_settings(), seed=st.integers(0, 2**32 - 1))
def test_every_accepted_configuration_keeps_every_state_safe(hz: float, safety: dict, seed: int) -> None:
    cell = accepted_cell(hz, safety)
    assume(cell is not None)  # refused at load: never runs. max_examples counts accepted ones only: >= 200
    f = SafetyFilter.from_config(cell)
    dt, rng, names = f.dt, np.random.default_rng(seed), f.robot_names
    for k in range(STATES):
        q, prev, nominal = {}, {}, {}
        for name in names:
            lower, upper, vmax, _ = _limits(f, name)
            span = upper - lower
            q[name] = rng.uniform(lower - 0.05 * span, upper + 0.05 * span) if k % 4 == 0 else \
                np.clip(HOME + rng.normal(0, 0.3, 7), lower, upper)
            prev[name] = rng.uniform(-1.2, 1.2, 7) * vmax if k % 3 else np.zeros(7)
            nominal[name] = np.zeros(7) if k % 5 == 0 else rng.uniform(-1.5, 1.5, 7) * vmax
        state = FilterState(float(k), q, prev, {})
        res = f.filter(state, nominal)
        for name in names:
            lower, upper, vmax, accel = _limits(f, name)
            cmd = res.command[name]
            assert np.isfinite(cmd).all()
            assert np.all(np.abs(cmd) <= vmax + EPS)  # never beyond the velocity limits
            if res.braking:
                _check_brake(q[name], prev[name], cmd, lower=lower, upper=upper, accel=accel, dt=dt)
            else:  # the QP's answer meets the hard rows (the acceleration row may yield by the relaxation)
                lo, hi = f.brakes[name].position.bounds(q[name], dt)
                assert np.all(cmd <= hi + 1e-6) and np.all(cmd >= lo - 1e-6)
                relax = 1.0 + cell.safety.acceleration_relax
                assert np.all(np.abs(cmd - prev[name]) <= relax * accel * dt + 1e-6)
        brake = f.brake(state)  # the fallback itself, for every state
        for name in names:
            lower, upper, _, accel = _limits(f, name)
            _check_brake(q[name], prev[name], brake[name], lower=lower, upper=upper, accel=accel, dt=dt)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(hz=st.sampled_from(RATES), safety=safety_settings(), seed=st.integers(0, 2**32 - 1))
def test_a_zero_nominal_from_rest_inside_the_limits_stays_zero(hz: float, safety: dict, seed: int) -> None:
    cell = accepted_cell(hz, {**safety, "workspace": {}})
    assume(cell is not None)
    # one arm (no distance rows, no soft rows): only the joint limits act
    solo = SafetyFilter(cell.safety, [("arm", RobotModel(), "chisel_tip")], cell.rates.control_hz)
    rng = np.random.default_rng(seed)
    lower, upper, _, _ = _limits(solo, "arm")
    zero = {"arm": np.zeros(7)}
    for k in range(STATES):
        if k % 3 == 0:  # right at a limit, or within the braking band of one
            q = np.where(rng.random(7) < 0.5, lower, upper) + rng.uniform(-1, 1, 7) * 1e-3
            q = np.clip(q, lower, upper)
        else:
            q = rng.uniform(lower, upper)
        res = solo.filter(FilterState(float(k), {"arm": q}, zero), zero)
        assert res.event is None and np.array_equal(res.command["arm"], np.zeros(7)), (q, res)
        assert np.array_equal(solo.brake(FilterState(float(k), {"arm": q}, zero))["arm"], np.zeros(7))
    # the pair near home: zero stays zero, unless the arms are closer than min_arm_distance (a violated band,
    # which the distance rows leave)
    pair = SafetyFilter.from_config(cell)
    for k in range(20):
        q = {n: np.clip(HOME + rng.normal(0, 0.1, 7), *_limits(pair, n)[:2]) for n in pair.robot_names}
        z = {n: np.zeros(7) for n in pair.robot_names}
        res = pair.filter(FilterState(float(k), q, z), z)
        assert res.event is None
        if not all(np.array_equal(v, np.zeros(7)) for v in res.command.values()):
            assert any(a.startswith("arm_distance") for a in res.active), res
            for n, v in res.command.items():  # leaving the violated band at the acceleration limit, no faster
                assert np.all(np.abs(v) <= pair.brakes[n].acceleration.accel * pair.dt + EPS)


@settings(max_examples=3000, deadline=None)
@given(accel=st.floats(1e-3, 1e6), hz=st.floats(1.0, 1e4), margin=st.floats(0.0, 1.0),
       seed=st.integers(0, 2**32 - 1), fraction=st.floats(1e-3, 1.0))
def test_the_brake_brakes_by_construction_for_any_numbers(accel: float, hz: float, margin: float, seed: int,
                                                          fraction: float) -> None:
    """Far outside what the loader accepts (a up to 1e6 rad/s^2, 1 Hz to 10 kHz): still never faster than the
    previous command, never turned toward a limit, and at rest inside the limits it stays at rest."""
    lim = MODEL.limits
    cols = slice(0, 7)
    pos = JointPositionLimit("arm", cols, lim.q_min, lim.q_max, margin=margin, accel=np.full(7, accel))
    brake = ArmBrake(pos, JointVelocityLimit("arm", cols, lim.qd_max, fraction),
                     JointAccelerationLimit("arm", cols, np.full(7, accel)))
    rng, dt = np.random.default_rng(seed), 1.0 / hz
    span = pos.upper - pos.lower
    for _ in range(20):
        q = rng.uniform(pos.lower - 0.1 * span, pos.upper + 0.1 * span)
        prev = rng.uniform(-2, 2, 7) * lim.qd_max * rng.choice([0.0, 1e-3, 1.0])
        cmd = brake.command(q, prev, dt)
        assert np.isfinite(cmd).all() and np.all(np.abs(cmd) <= fraction * lim.qd_max + EPS)
        _check_brake(q, prev, cmd, lower=pos.lower, upper=pos.upper, accel=np.full(7, accel), dt=dt)
        inside = rng.uniform(pos.lower, pos.upper)
        assert np.array_equal(brake.command(inside, np.zeros(7), dt), np.zeros(7))


def test_the_issues_example_is_refused_and_would_no_longer_move_the_arm() -> None:
    text = SIM.replace("acceleration_limit: 10.0", "acceleration_limit: 1.0e5")
    with pytest.raises(ConfigError, match="acceleration_limit"):
        parse_cell_config(text)
    # built past the loader, the shield still keeps a zero nominal at rest, next to joint 7's limit too
    cell = parse_cell_config(SIM)
    cell = cell.model_copy(update={"safety": cell.safety.model_copy(update={"acceleration_limit": 1.0e5})})
    f = SafetyFilter.from_config(cell)
    q = {n: HOME.copy() for n in f.robot_names}
    q["chisel_arm"][6] = f.brakes["chisel_arm"].position.upper[6] - 0.01
    z = {n: np.zeros(7) for n in f.robot_names}
    prev = z
    for k in range(120):  # 2 s at 60 Hz
        res = f.filter(FilterState(k / 60, q, prev), z)
        prev = res.command
        q = {n: q[n] + prev[n] / 60 for n in q}
        assert all(np.array_equal(v, np.zeros(7)) for v in prev.values()), (k, res)
