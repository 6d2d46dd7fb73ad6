"""Safety monitor: the paper's safety stops."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.config.cell import load_cell_config
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.safety import SafetyMonitor
from dpaftg_ctrl.types import FastObservation, GripperState, JointState, SafetyEventKind, Severity, Wrench

CELL = load_cell_config("configs/cells/sim_pair.yaml")
NAMES = [r.name for r in CELL.robots]
HOME = {r.name: np.array(r.initial_q) for r in CELL.robots}
ZERO = {n: np.zeros(7) for n in NAMES}


def obs(t: float, q=None, force=(0.0, 0.0, 5.0), *, joint_age: float = 0.0, wrench_age: float = 0.0,
        drop: tuple[str, ...] = ()) -> FastObservation:
    q = q or HOME
    joints = {n: JointState(t - joint_age, q[n], np.zeros(7)) for n in NAMES if n not in drop}
    wrenches = {} if "chisel_ft" in drop else {"chisel_ft": Wrench(t - wrench_age, np.array(force), np.zeros(3))}
    grippers = {} if "gripper" in drop else {"gripper": GripperState(t, 0.05)}
    return FastObservation(t, joints, wrenches, grippers)


@pytest.fixture
def m() -> SafetyMonitor:
    return SafetyMonitor.from_config(CELL)


def kinds(events) -> set[SafetyEventKind]:
    assert all(e.severity is Severity.STOP and e.source == "safety_monitor" for e in events)
    return {e.kind for e in events}


def test_quiet_when_all_is_well(m: SafetyMonitor) -> None:
    for k in range(10):
        assert m.check(obs(k / 60), ZERO) == []


def test_force_above_abort_stops(m: SafetyMonitor) -> None:
    assert m.check(obs(0.0, force=(0.0, 40.0, 40.0)), ZERO) == []  # |F| = 56.6 N < 60 N
    events = m.check(obs(0.1, force=(0.0, 45.0, 45.0)), ZERO)  # 63.6 N
    assert kinds(events) == {SafetyEventKind.FORCE_ABORT}
    assert events[0].data["force"] == pytest.approx(np.hypot(45.0, 45.0))


def test_joint_limit_reached_stops(m: SafetyMonitor) -> None:
    lim = RobotModel().limits
    q = {n: v.copy() for n, v in HOME.items()}
    q["gripper_arm"][5] = lim.q_max[5] - 0.005
    events = m.check(obs(0.0, q=q), ZERO)
    assert SafetyEventKind.JOINT_LIMIT in kinds(events)
    assert next(e for e in events if e.kind is SafetyEventKind.JOINT_LIMIT).data["joints"] == [5]


def test_tracking_error_stops_and_reset_reseeds(m: SafetyMonitor) -> None:
    command = {"chisel_arm": np.array([0.5, 0, 0, 0, 0, 0, 0.0]), "gripper_arm": np.zeros(7)}
    stopped_at = None
    for k in range(60):  # commanded 0.5 rad/s on joint 0, but the robot does not move
        events = m.check(obs(k / 60), command)
        if events:
            assert kinds(events) == {SafetyEventKind.TRACKING_ERROR}
            stopped_at = k / 60
            break
    assert stopped_at == pytest.approx(CELL.safety.tracking_error_limit / 0.5, abs=2 / 60)
    m.reset()
    assert m.check(obs(2.0), ZERO) == []


def test_tracking_follows_a_robot_that_moves(m: SafetyMonitor) -> None:
    command = {"chisel_arm": np.full(7, 0.2), "gripper_arm": np.zeros(7)}
    q = {n: v.copy() for n, v in HOME.items()}
    for k in range(120):
        assert m.check(obs(k / 60, q=q), command) == []
        q["chisel_arm"] = q["chisel_arm"] + 0.2 / 60


@pytest.mark.parametrize(("kwargs", "device"), [
    ({"wrench_age": 0.2}, "chisel_ft"),
    ({"drop": ("gripper_arm",)}, "gripper_arm"), ({"drop": ("chisel_ft",)}, "chisel_ft"),
    ({"drop": ("gripper",)}, "gripper")])
def test_stale_or_missing_samples_stop(m: SafetyMonitor, kwargs: dict, device: str) -> None:
    events = m.check(obs(1.0, **kwargs), ZERO)
    stale = [e for e in events if e.kind is SafetyEventKind.STALE_SENSOR]
    assert [e.data["device"] for e in stale] == [device]


def test_workspace_drift_stops(m: SafetyMonitor) -> None:
    q = {n: v.copy() for n, v in HOME.items()}
    q["chisel_arm"][0] = -1.2  # swings the chisel far out of its box
    assert SafetyEventKind.WORKSPACE in kinds(m.check(obs(0.0, q=q), ZERO))


def test_non_finite_command_stops(m: SafetyMonitor) -> None:
    bad = {"chisel_arm": np.full(7, np.nan), "gripper_arm": np.zeros(7)}
    assert kinds(m.check(obs(0.0), bad)) == {SafetyEventKind.NON_FINITE_INPUT}


def test_camera_staleness(m: SafetyMonitor) -> None:
    events = m.check_frames(5.0, {})
    assert len(events) == len(CELL.cameras)
    assert all(e.kind is SafetyEventKind.STALE_SENSOR for e in events)


def test_old_joint_states_stop(m: SafetyMonitor) -> None:
    events = m.check(obs(1.0, joint_age=0.2), ZERO)
    stale = sorted(e.data["device"] for e in events if e.kind is SafetyEventKind.STALE_SENSOR)
    assert stale == ["chisel_arm", "gripper_arm"]
    assert events[0].data["age"] == pytest.approx(0.2)


def test_a_sample_stamped_ahead_of_the_clock_stops(m: SafetyMonitor) -> None:
    tol = CELL.safety.future_stamp_tolerance_s
    assert m.check(obs(1.0, wrench_age=-0.5 * tol, joint_age=-0.5 * tol), ZERO) == []  # within the tolerance
    events = m.check(obs(1.0, wrench_age=-1e6), ZERO)  # stamped 1e6 s ahead: it cannot be judged fresh
    assert kinds(events) == {SafetyEventKind.STALE_SENSOR}
    assert "ahead of the clock" in events[0].message and events[0].data["device"] == "chisel_ft"
    assert kinds(m.check(obs(2.0, joint_age=-2 * tol), ZERO)) == {SafetyEventKind.STALE_SENSOR}
