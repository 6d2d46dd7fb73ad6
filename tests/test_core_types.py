from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.clock import SimClock, WallClock
from dpaftg_ctrl.types import (
    Action,
    Frame,
    GripperCommand,
    GripperState,
    Intrinsics,
    JointState,
    SafetyEvent,
    SafetyEventKind,
    Severity,
    Wrench,
)


def test_joint_state_validates_and_freezes():
    q = np.zeros(7)
    js = JointState(0.1, q, np.ones(7))
    q[0] = 5.0  # the sample holds its own copy
    assert js.q[0] == 0.0 and js.q.dtype == np.float64
    with pytest.raises(ValueError):
        js.q[0] = 1.0  # read-only
    with pytest.raises(ValueError, match="qd"):
        JointState(0.0, np.zeros(7), np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        JointState(0.0, [0.0, np.nan, 0, 0, 0, 0, 0], np.zeros(7))
    with pytest.raises(ValueError, match="stamp"):
        JointState(float("inf"), np.zeros(7), np.zeros(7))


def test_wrench_vector_round_trip_and_norm():
    w = Wrench.from_vector(1.0, [3.0, 4.0, 0.0, 0.1, 0.2, 0.3], frame="ft_sensor")
    assert w.force_norm == pytest.approx(5.0)
    np.testing.assert_array_equal(w.as_vector(), [3, 4, 0, 0.1, 0.2, 0.3])
    with pytest.raises(ValueError):
        Wrench(0.0, [1.0, 2.0], [0.0, 0.0, 0.0])


def test_frame_checks_image_layout():
    intr = Intrinsics(4, 2, 10.0, 10.0, 2.0, 1.0)
    Frame(0.0, np.zeros((2, 4, 3), np.uint8), intr, depth=np.zeros((2, 4), np.uint16))
    with pytest.raises(ValueError, match="uint8"):
        Frame(0.0, np.zeros((2, 4, 3), np.float32), intr)
    with pytest.raises(ValueError, match="differs from intrinsics"):
        Frame(0.0, np.zeros((4, 2, 3), np.uint8), intr)
    with pytest.raises(ValueError, match="depth"):
        Frame(0.0, np.zeros((2, 4, 3), np.uint8), intr, depth=np.zeros((2, 4), np.float32))
    with pytest.raises(ValueError):
        Intrinsics(0, 2, 1.0, 1.0, 0.0, 0.0)


def test_action_vector_layout_follows_robot_order():
    a = Action({"b": np.arange(3.0), "a": np.arange(3.0, 5.0)}, {"g": GripperCommand(0.02)})
    np.testing.assert_array_equal(a.to_vector(["a", "b"]), [3, 4, 0, 1, 2])
    back = Action.from_vector(a.to_vector(["a", "b"]), ["a", "b"], [2, 3])
    np.testing.assert_array_equal(back.joint_velocities["b"], [0, 1, 2])
    with pytest.raises(ValueError):
        Action({"a": [np.nan]})
    with pytest.raises(ValueError):
        Action.from_vector(np.zeros(4), ["a", "b"], [2, 3])
    assert Action.zeros({"a": 7}).joint_velocities["a"].shape == (7,)


def test_gripper_types_refuse_bad_values():
    with pytest.raises(ValueError):
        GripperCommand(-0.01)
    with pytest.raises(ValueError):
        GripperCommand(float("nan"))
    with pytest.raises(ValueError):
        GripperState(0.0, float("inf"))


def test_safety_event_serialises():
    ev = SafetyEvent(1.5, SafetyEventKind.FORCE_ABORT, Severity.STOP, "monitor", "62 N", {"force": 62.0})
    assert ev.to_dict() == {"stamp": 1.5, "kind": "force_abort", "severity": "STOP", "source": "monitor",
                            "message": "62 N", "data": {"force": 62.0}}


def test_sim_clock_only_moves_forward():
    c = SimClock()
    assert c.simulated and c.now() == 0.0
    c.advance(0.5)
    c.sleep_until(0.75)
    assert c.now() == pytest.approx(0.75)
    c.sleep_until(0.1)  # in the past: no change
    assert c.now() == pytest.approx(0.75)
    with pytest.raises(ValueError):
        c.advance(-1.0)
    with pytest.raises(ValueError):
        c.set(0.2)


def test_wall_clock_sleeps_until_the_deadline():
    c = WallClock()
    t0 = c.now()
    c.sleep_until(t0 + 0.01)
    assert c.now() >= t0 + 0.01
    assert not c.simulated
