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
    f = w.sheet.layout.flaps[flap]
    rot = np.array([[np.cos(w.sheet.yaw), -np.sin(w.sheet.yaw)], [np.sin(w.sheet.yaw), np.cos(w.sheet.yaw)]])
    xy = w.sheet.origin[:2] + rot @ f.edge_point
    for _ in range(steps):
        pos = [xy[0], xy[1], w.sheet.origin[2]]
        w.c.applyExternalForce(w.sheet.body, flap, [0, 0, force], pos, p.WORLD_FRAME)
        w.advance(w.h)


def test_bonds_hold_the_resting_sheet_and_carry_its_weight(world):
    world.advance(0.5)
    assert world.signals.released == 0
    tension = world.sheet.tensions()
    assert tension.sum() == pytest.approx(-world.sheet.mass * 9.81, rel=0.35)  # compression on the magnets
    assert abs(world.signals.sheet_lift) < 2e-4


def test_lifting_an_edge_loads_nearby_bonds_more_than_far_ones(world):
    world.advance(0.1)
    _pull_edge(world, 1, 3.0, 120)  # below every strength (6 N): nothing releases
    t = world.sheet.tensions()
    assert world.signals.released == 0
    n = len(t)
    ring = [min(abs(i - 1), n - abs(i - 1)) for i in range(n)]
    near = [t[i] for i in range(n) if ring[i] <= 1]
    far = np.mean([t[i] for i in range(n) if ring[i] >= 4])
    assert sum(near) > 0.7 * 3.0  # the pulled flap's own magnet and its neighbours carry most of the pull
    assert np.mean(near) > 5 * max(far, 0.05)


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
    released = set(np.flatnonzero(~world.sheet.bonds.held))
    world.advance(0.5)  # pulling stopped: released bonds stay released
    assert released <= set(np.flatnonzero(~world.sheet.bonds.held))


def test_a_sheet_free_of_every_bond_has_its_own_mass_and_falls_at_g(world):
    sheet, c = world.sheet, world.c
    raised = c.getDynamicsInfo(sheet.body, -1)[0]
    assert raised > sheet.plate_dynamics[0] and sheet.plate_lift > 0  # raised for the stiff bonds
    sheet.release(np.arange(len(sheet.bonds) - 1))
    world.advance(1 / 60)
    assert sheet.plate_lift > 0  # one bond still holds: still raised
    sheet.release(np.array([len(sheet.bonds) - 1]))
    world.advance(1 / 60)
    assert sheet.plate_lift == 0.0
    assert c.getDynamicsInfo(sheet.body, -1)[0] == pytest.approx(
        sheet.plate_dynamics[0])
    # held 5 cm over the substrate and let go: 0.1 s of free fall is g t^2 / 2 = 49 mm (with ten times its
    # mass under its own weight it fell 2 mm)
    pos, orn = c.getBasePositionAndOrientation(sheet.body)
    c.resetBasePositionAndOrientation(sheet.body, [pos[0], pos[1], pos[2] + 0.05], orn)
    c.resetBaseVelocity(sheet.body, [0, 0, 0], [0, 0, 0])
    z0 = sheet.lift_now()
    for _ in range(6):
        world.advance(1 / 60)
    assert z0 - sheet.lift_now() == pytest.approx(0.5 * 9.81 * 0.1**2, rel=0.1)


def test_force_sensor_reads_the_tool_weight_and_no_contact_at_rest(world):
    world.advance(0.3)
    assert np.linalg.norm(world.chisel.contact_force()) < 0.2
    assert np.linalg.norm(world.chisel.sensor_frame()[:3]) == pytest.approx(world.chisel.mass * 9.81, rel=0.05)


def test_same_seed_same_world_and_episode_reset_redraws():
    cfg = parse_cell_config(CELL.replace("strength_spread: 0.0", "strength_spread: 0.3"))
    a, b = PybulletWorld(cfg, SimClock()), PybulletWorld(cfg, SimClock())
    try:
        assert np.array_equal(a.sheet.bonds.strength, b.sheet.bonds.strength)
        for w in (a, b):
            _pull_edge(w, 3, 12.0, 60)
        assert np.array_equal(a.sheet.tensions(), b.sheet.tensions(), equal_nan=True)
        before = a.sheet.bonds.strength.copy()
        a.reset_episode(11)
        assert a.signals.released == 0 and not np.array_equal(a.sheet.bonds.strength, before)
        assert "bond_strengths" in a.task_hidden() and "bond_strengths" not in str(a.task_context())
    finally:
        a.close()
        b.close()


def _arm_world(hz: int, q0: str = "[0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]") -> PybulletWorld:
    cell = CELL.replace("physics_hz: 600", f"physics_hz: {hz}").replace(
        "initial_q: [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]", f"initial_q: {q0}")
    return PybulletWorld(parse_cell_config(cell), SimClock())


@pytest.mark.parametrize("hz", [600, 1020])
def test_arm_holds_a_steady_load_with_its_full_joint_stiffness(hz):
    """q_cmd - q = K^-1 J^T F under a steady force F on the tool: the wrist too (an implicit spring had held a
    load with a fifth of joint 7's stiffness: the held sheet bent it 0.15 rad, tracking aborts)."""
    w = _arm_world(hz)
    try:
        arm = w.arms["chisel_arm"]
        force = np.array([0.0, 12.0, 0.0])
        for _ in range(round(0.8 * hz)):
            pos, orn = w.c.getBasePositionAndOrientation(w.chisel.body)
            rot = np.array(w.c.getMatrixFromQuaternion(orn)).reshape(3, 3)
            tip = np.array(pos) + rot @ w.chisel.tip_in_body
            w.c.applyExternalForce(w.chisel.body, -1, force.tolist(), tip.tolist(), p.WORLD_FRAME)
            w.advance(w.h)
        arm.model.update(arm.q)
        jac = arm.model.frame_jacobian("chisel_tip")[:3]
        expected = (jac.T @ force) / arm.stiffness
        deflection = arm.q - arm.q_cmd
        assert np.abs(expected[6]) > 5e-3  # the load turns the wrist
        assert np.allclose(deflection, expected, rtol=0.1, atol=1e-3)
        assert np.abs(arm.qd).max() < 1e-3  # settled
    finally:
        w.close()


@pytest.mark.parametrize("hz", [600, 1020])
def test_wrist_is_stable_with_joints_3_and_5_aligned(hz):
    """Elbow straight: joints 3 and 5 share an axis and their counter-rotation has little inertia (the mode an
    explicit damping law drove into a growing 2-step oscillation, 130 N on the F/T)."""
    w = _arm_world(hz, "[0.0, 0.5, 0.0, 0.0, 0.0, 1.2, 0.0]")
    try:
        w.arms.command_velocity("chisel_arm", np.array([0.0, 0.0, 0.3, 0.0, -0.3, 0.0, 0.2]))
        w.advance(0.1)
        w.arms.command_velocity("chisel_arm", np.zeros(7))
        w.advance(0.4)
        peaks = []
        for _ in range(30):
            w.advance(1 / 60)
            peaks.append(w.signals.force_peak_tick)
        assert max(peaks) < 0.3  # nothing touches the tool: no force but noise
        assert np.abs(w.arms["chisel_arm"].qd).max() < 1e-2
    finally:
        w.close()


def test_bond_tensions_follow_the_magnet_points(world):
    """The bond map (linear in the sheet's state about each tick's start) against the exact spring law at the
    flaps' magnet points, with an edge lifted and the plate tilted."""
    from dpaftg_ctrl.drivers.sim.sheet import BOND_STIFFNESS

    world.advance(0.1)
    _pull_edge(world, 2, 4.0, 200)
    c, body, b = world.c, world.sheet.body, world.sheet.bonds
    exact = []
    for i, flap in enumerate(world.sheet.layout.flaps):
        pos, orn = c.getLinkState(body, i, computeForwardKinematics=True)[4:6]  # the hinge frame
        rot = np.array(c.getMatrixFromQuaternion(orn)).reshape(3, 3)
        point = np.array(pos) + rot @ np.r_[flap.magnet - flap.hinge, 0.0]
        exact.append(BOND_STIFFNESS * (point[2] - b.anchor[i, 2]))
    exact = np.array(exact)
    assert exact.max() > 1.0  # the pulled edge loads its magnet
    assert np.allclose(world.sheet.tensions(), exact, atol=0.05 + 0.02 * np.abs(exact).max())


def test_the_sim_cell_runs_physics_and_its_force_sensor_at_1_khz_or_more():
    from pathlib import Path

    from dpaftg_ctrl.config import load_cell_config

    cfg = load_cell_config(Path(__file__).resolve().parents[1] / "configs/cells/sim_pair.yaml")
    assert cfg.simulation.physics_hz >= 1000
    assert cfg.force_sensors[0].rate_hz == cfg.simulation.physics_hz  # one F/T sample per physics step


def test_samples_after_an_episode_reset_are_of_the_new_episode():
    """Devices measure at the end of every advance; a reset moves the arms without a step, so the samples
    cached before it must not be handed out after it (the first read used to be the old episode's pose)."""
    from dpaftg_ctrl.cell import Cell

    cell = Cell.from_config(parse_cell_config(CELL))
    with cell:
        world, robot, ft = cell.stepper, cell.robots["chisel_arm"], cell.force_sensors["ft"]
        world.reset_episode(0)
        world.arms.command_velocity("chisel_arm", np.full(7, 0.3))
        for _ in range(30):
            world.advance(1 / 60)
        moved = robot.read().q.copy()
        first_wrench = ft.read()
        world.reset_episode(1)
        after = robot.read()
        assert np.abs(moved - world.arms["chisel_arm"].q_home).max() > 0.1
        np.testing.assert_allclose(after.q, world.arms["chisel_arm"].q, atol=1e-9)  # the reset pose, not `moved`
        assert ft.read() is not first_wrench


def test_force_noise_of_an_episode_depends_on_its_seed_only():
    from dpaftg_ctrl.cell import Cell

    def readings(seeds):
        cell = Cell.from_config(parse_cell_config(CELL))
        out = []
        with cell:
            for s in seeds:
                cell.stepper.reset_episode(s)
                vals = []
                for _ in range(5):
                    cell.stepper.advance(1 / 60)
                    vals.append(cell.force_sensors["ft"].read().as_vector())
                out.append(np.array(vals))
        return out

    alone = readings([3])[0]
    after_another = readings([0, 3])[1]
    np.testing.assert_array_equal(alone, after_another)
