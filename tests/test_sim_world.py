"""The simulated world: bonds hold, share load locally, release progressively and stay released."""

from __future__ import annotations

import itertools

import numpy as np
import pybullet as p
import pytest

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.config import parse_cell_config
from dpaftg_ctrl.drivers.sim.world import PybulletWorld

CELL = """
name: sim_world_test
rates: {control_hz: 60, planner_hz: 5}
simulation: {physics_hz: 600, solver_iterations: 60, workpiece: square, seed: 5,
             jitter: {scale: 0.0, xy: 0.0, yaw: 0.0},
             bonds: {strength_mean: 6.0, strength_spread: 0.0, spatial_variation: 0.0, fatigue_rate: 0.0}}
robots:
  - {name: chisel_arm, type: pybullet, tool_frame: chisel_tip, base_pose: {xyz: [0.0, -0.45, 0.0]},
     initial_q: [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]}
force_sensors:
  - {name: ft, type: pybullet, robot: chisel_arm}
"""


@pytest.fixture
def world():
    w = PybulletWorld(parse_cell_config(CELL), SimClock())
    yield w
    w.close()


def _pull_edge(w: PybulletWorld, flap: int, force: float, steps: int) -> None:
    """Pull the outer edge of one flap straight up with ``force`` N for ``steps`` physics steps."""
    f = w.layout.flaps[flap]
    rot = np.array([[np.cos(w.sheet_yaw), -np.sin(w.sheet_yaw)], [np.sin(w.sheet_yaw), np.cos(w.sheet_yaw)]])
    xy = w.sheet_origin[:2] + rot @ f.edge_point
    for _ in range(steps):
        pos = [xy[0], xy[1], w.sheet_origin[2]]
        w.c.applyExternalForce(w.sheet.body, flap, [0, 0, force], pos, p.WORLD_FRAME)
        w.advance(w.h)


def test_bonds_hold_the_resting_sheet_and_carry_its_weight(world):
    world.advance(0.5)
    assert world.signals.released == 0
    tension = world.bond_tensions()
    assert tension.sum() == pytest.approx(-world.sheet.mass * 9.81, rel=0.35)  # compression on the magnets
    assert abs(world.signals.sheet_lift) < 2e-4


def test_lifting_an_edge_loads_nearby_bonds_more_than_far_ones(world):
    world.advance(0.1)
    _pull_edge(world, 1, 3.0, 120)  # below every strength (6 N): nothing releases
    t = world.bond_tensions()
    assert world.signals.released == 0
    n = len(t)
    ring = [min(abs(i - 1), n - abs(i - 1)) for i in range(n)]
    near = np.mean([t[i] for i in range(n) if ring[i] <= 1])
    far = np.mean([t[i] for i in range(n) if ring[i] >= 4])
    assert near > 0.8  # the pulled flap's own magnet and its neighbours carry the pull
    assert near > 5 * max(far, 0.05)


def test_release_is_progressive_and_permanent(world):
    world.advance(0.1)
    released_over_time = []
    for force in np.linspace(2.0, 30.0, 15):
        _pull_edge(world, 1, float(force), 24)
        released_over_time.append(world.signals.released)
    assert released_over_time[-1] >= 2
    assert all(b >= a for a, b in itertools.pairwise(released_over_time))
    assert released_over_time[0] == 0  # not all at once: the first pulls release nothing
    first = [e["bond"] for e in world.signals.events if e["kind"] == "bond_release"][:2]
    assert set(first) <= {0, 1, 2}  # it starts where the sheet is pulled
    released = {b.index for b in world.bonds if b.constraint is None}
    world.advance(0.5)  # pulling stopped: released bonds stay released
    assert released <= {b.index for b in world.bonds if b.constraint is None}


def test_force_sensor_reads_the_tool_weight_and_no_contact_at_rest(world):
    world.advance(0.3)
    assert np.linalg.norm(world.contact_force_world()) < 0.2
    assert np.linalg.norm(world.ft_sensor_frame()[:3]) == pytest.approx(world.chisel.mass * 9.81, rel=0.05)


def test_same_seed_same_world_and_episode_reset_redraws():
    cfg = parse_cell_config(CELL.replace("strength_spread: 0.0", "strength_spread: 0.3"))
    a, b = PybulletWorld(cfg, SimClock()), PybulletWorld(cfg, SimClock())
    try:
        assert [x.strength for x in a.bonds] == [x.strength for x in b.bonds]
        for w in (a, b):
            _pull_edge(w, 3, 12.0, 60)
        assert np.array_equal(a.bond_tensions(), b.bond_tensions(), equal_nan=True)
        before = [x.strength for x in a.bonds]
        a.reset_episode(11)
        assert a.signals.released == 0 and [x.strength for x in a.bonds] != before
        assert "bond_strengths" in a.task_hidden() and "bond_strengths" not in str(a.task_context())
    finally:
        a.close()
        b.close()
