"""The shield is safe for every configuration it accepts, not only for every state: property tests draw cell
configurations (rates, acceleration and velocity limits, margins, tolerances, backends) as well as states,
including states beyond the limits and previous commands the limits would not have allowed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dpaftg_ctrl.config import ConfigError, parse_cell_config
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.safety import FilterState, SafetyFilter
from dpaftg_ctrl.safety.braking import ArmBrake
from dpaftg_ctrl.safety.limits import JointAccelerationLimit, JointPositionLimit, JointVelocityLimit
from dpaftg_ctrl.safety.testing import ShieldKit, assert_brakes, assert_result_safe
from dpaftg_ctrl.safety.testing.checks import BRAKE_EPS, brake_margins
from dpaftg_ctrl.safety.testing.kit import JointEnvelope
from dpaftg_ctrl.safety.testing.sampling import NumpySource, draw_joint_positions, draw_nominal, draw_previous
from dpaftg_ctrl.safety.testing.strategies import cell_configurations

SIM = Path("configs/cells/sim_pair.yaml").read_text()
BASE = yaml.safe_load(SIM)
HOME = np.array([0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0])
MODEL = RobotModel()
STATES = 100
EPS = 1e-9
HEALTH = [HealthCheck.too_slow, HealthCheck.filter_too_much]


def _limits(f: SafetyFilter, name: str) -> tuple[np.ndarray, ...]:
    b = f.brakes[name]
    return b.position.lower, b.position.upper, b.velocity.hi, b.acceleration.accel


@settings(max_examples=200, deadline=None, suppress_health_check=HEALTH)
@given(cell=cell_configurations(BASE), seed=st.integers(0, 2**32 - 1))
def test_every_accepted_configuration_keeps_every_state_safe(cell, seed: int) -> None:
    """Refused configurations never run (the strategy rejects them), so max_examples counts accepted ones."""
    kit = ShieldKit(cell)
    src = NumpySource(np.random.default_rng(seed))
    for k in range(STATES):
        q, prev = {}, {}
        for name in kit.robot_names:
            q[name] = draw_joint_positions(kit, src, name, "beyond" if k % 4 == 0 else "home")
            prev[name] = draw_previous(kit, src, name, q[name], consistent=False) if k % 3 else np.zeros(7)
        nominal = {n: np.zeros(7) for n in q} if k % 5 == 0 else draw_nominal(kit, src)
        state = FilterState(float(k), q, prev, {})
        # never beyond the velocity limits; unbraked, every hard row (the acceleration row yielding only by the
        # relaxation); braked, and the fallback itself for every state: decelerating or returning inward
        assert_result_safe(kit, state, kit.filter.filter(state, nominal))
        assert_brakes(kit, state, kit.filter.brake(state))


@settings(max_examples=200, deadline=None, suppress_health_check=HEALTH)
@given(cell=cell_configurations(BASE, workspace=False), seed=st.integers(0, 2**32 - 1))
def test_a_zero_nominal_from_rest_inside_the_limits_stays_zero(cell, seed: int) -> None:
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
    env = JointEnvelope(lim.q_min, lim.q_max, pos.lower, pos.upper, fraction * lim.qd_max, np.full(7, accel))
    span = pos.upper - pos.lower
    for _ in range(20):
        q = rng.uniform(pos.lower - 0.1 * span, pos.upper + 0.1 * span)
        prev = rng.uniform(-2, 2, 7) * lim.qd_max * rng.choice([0.0, 1e-3, 1.0])
        cmd = brake.command(q, prev, dt)
        assert np.isfinite(cmd).all() and np.all(np.abs(cmd) <= env.vmax + EPS)
        margin = brake_margins(env, dt, q, prev, cmd)  # the kit's own judgement of a brake (no cell needed)
        assert np.all(margin >= -BRAKE_EPS), (np.flatnonzero(margin < -BRAKE_EPS), q, prev, cmd)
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
