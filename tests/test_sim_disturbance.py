"""simulation.command_disturbance: the DART offset on the simulated arms -- off by default, bounded, seeded."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.cell import Cell
from dpaftg_ctrl.config import ConfigError, parse_cell_config
from dpaftg_ctrl.robot_model import RobotModel

CELL = """
name: disturbance_test
rates: {control_hz: 60, planner_hz: 5}
simulation: {physics_hz: 600, workpiece: square, seed: 5, render_cameras: false%s}
robots:
  - {name: chisel_arm, type: pybullet, tool_frame: chisel_tip, base_pose: {xyz: [0.0, -0.45, 0.0]},
     initial_q: [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]}
"""


def _hold(extra: str, seed: int, ticks: int = 120) -> np.ndarray:
    """Joint positions of an arm commanded to hold still, tick by tick."""
    cell = Cell.from_config(parse_cell_config(CELL % extra))
    with cell:
        cell.stepper.reset_episode(seed)
        robot = cell.robots["chisel_arm"]
        out = []
        for _ in range(ticks):
            robot.command_velocity(np.zeros(7))
            cell.stepper.advance(1 / 60)
            out.append(robot.read().q.copy())
    return np.array(out)


def test_off_by_default_the_arm_holds_its_pose():
    q = _hold("", 0)
    assert np.abs(q - q[0]).max() < 2e-3


def test_the_offset_moves_the_arm_within_a_few_std_and_depends_on_the_seed_only():
    extra = ", command_disturbance: {joint_offset_std: 0.004, correlation_s: 0.3}"
    a, b, c = _hold(extra, 0), _hold(extra, 0), _hold(extra, 1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    drift = np.abs(a - a[0])
    assert drift.max() > 1e-3  # it does move the arm
    assert drift.max() < 6 * 0.004 + 2e-3  # an offset about the command, not a random walk


def test_an_offset_beyond_its_bound_is_refused():
    with pytest.raises(ConfigError, match="joint_offset_std"):
        parse_cell_config(CELL % ", command_disturbance: {joint_offset_std: 0.5}")


def test_a_window_moves_the_offset_only_inside_it_and_holds_it_after():
    extra = ", command_disturbance: {joint_offset_std: 0.01, correlation_s: 0.3, window_s: [0.5, 1.0]}"
    q = _hold(extra, 0, ticks=120)  # 2 s
    before, inside, after = q[:28], q[32:58], q[66:]  # a few ticks of the arm's own lag at each edge left out
    assert np.abs(before - q[0]).max() < 2e-3  # no offset before the window
    assert np.abs(inside - q[0]).max() > 3e-3  # it moves inside the window
    assert np.abs(after - after[0]).max() < 2e-3  # held after it: the arm stays where it was pushed
    assert np.abs(after[0] - q[0]).max() > 1e-3


def test_a_window_that_ends_before_it_starts_is_refused():
    with pytest.raises(ConfigError, match="window_s"):
        parse_cell_config(CELL % ", command_disturbance: {joint_offset_std: 0.01, window_s: [2.0, 1.0]}")


def _tool_path(extra: str, seed: int, ticks: int = 90) -> np.ndarray:
    """The chisel tip's world position, tick by tick, of an arm commanded to hold still."""
    cell = Cell.from_config(parse_cell_config(CELL % extra))
    with cell:
        cell.stepper.reset_episode(seed)
        robot = cell.robots["chisel_arm"]
        model = RobotModel(base=cell.stepper.arms["chisel_arm"].model.base)
        out = []
        for _ in range(ticks):
            robot.command_velocity(np.zeros(7))
            cell.stepper.advance(1 / 60)
            out.append(model.forward(robot.read().q, "chisel_tip")[:3, 3])
    return np.array(out)


# press_near_m 1 m: the whole workspace is "near the substrate", so the press moves from the first tick
NEAR_EVERYWHERE = ", command_disturbance: {press_std: 0.004, correlation_s: 0.3, press_near_m: 1.0, press_direction: "


def test_the_press_pushes_the_tip_down_only_and_depends_on_the_seed_only():
    extra = NEAR_EVERYWHERE + "down}"
    a, b, c = _tool_path(extra, 0), _tool_path(extra, 0), _tool_path(extra, 1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    dz = a[:, 2] - a[0, 2]
    assert dz.min() < -1.5e-3  # it does push the tip down ...
    assert dz.max() < 0.5e-3  # ... never up (the depth is |x|)
    assert np.abs(a[:, :2] - a[0, :2]).max() < 0.5 * np.abs(dz).max()  # along world z, not sideways


def test_both_ways_the_press_also_lifts_the_tip():
    a = _tool_path(NEAR_EVERYWHERE + "both}", 0, ticks=240)
    dz = a[:, 2] - a[0, 2]
    assert dz.min() < -1e-3 and dz.max() > 1e-3
    assert np.abs(a[:, :2] - a[0, :2]).max() < 0.5 * np.abs(dz).max()


def test_the_press_stays_off_while_the_tip_is_far_from_the_substrate():
    far = _tool_path(", command_disturbance: {press_std: 0.004, correlation_s: 0.3}", 0)  # the home pose
    assert np.abs(far - far[0]).max() < 1e-3


def test_a_press_beyond_its_bound_is_refused():
    with pytest.raises(ConfigError, match="press_std"):
        parse_cell_config(CELL % ", command_disturbance: {press_std: 0.05}")
