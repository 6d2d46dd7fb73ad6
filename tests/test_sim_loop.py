"""The world's tuned physics loop gives the same bits as the plain reference loop, tick by tick, through every
path of a tick: both arms moving and stopping, bond releases, a new sheet map within a tick, no bond left, a
grasp, its load checks and a slip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.drivers.sim.bodies import quat_from_matrix
from dpaftg_ctrl.drivers.sim.loop import physics_loop, reference_loop
from dpaftg_ctrl.drivers.sim.world import PybulletWorld

CELL = Path(__file__).resolve().parents[1] / "configs" / "cells" / "sim_pair.yaml"


def _state(w: PybulletWorld) -> dict[str, np.ndarray]:
    """Everything a tick leaves behind that the next one or a device reads."""
    out = {}
    for name, a in w.arms.items():
        out[name] = np.concatenate([a.q, a.qd, a.tau, a.q_cmd, a.qd_cmd, a.gravity_tau, a.implicit_damping.ravel()])
    sheet, chisel, gripper, sig = w.sheet, w.chisel, w.gripper, w.signals
    s = sheet.read_state()
    out["sheet"] = np.concatenate([np.concatenate([np.asarray(v, dtype=float) for v in s]), sheet.tensions(),
                                   sheet.bonds.load, sheet.bonds.effective, sheet.q0, [sheet.settle]])
    out["map"] = np.concatenate([sheet.map.gain.ravel(), sheet.map.y_lin, sheet.map.hinge.ravel()])
    out["ft"] = np.concatenate([chisel.wrench_world, np.array([[st, *v[:6]] for st, v in chisel.history]).ravel()])
    out["gripper"] = np.array([*gripper.motion(), gripper.load, gripper.holding, gripper.blocked])
    out["signals"] = np.concatenate([sig.force_world, [sig.force_peak_tick], sig.force_peak_vec,
                                     [sig.gouge_force, sig.tip_depth, sig.released, sig.sheet_lift, sig.grip_load]])
    return out


def _hold_flap_in_gripper(w: PybulletWorld, flap: int) -> None:
    """Put the (freed) sheet upright between the nearly closed fingers, the flap's magnet point between them."""
    c, sheet, g = w.c, w.sheet, w.gripper
    arm = w.arms[g.arm]
    pos, orn = c.getLinkState(arm.body, arm.links["iiwa_flange"], computeForwardKinematics=True)[4:6]
    flange = np.array(c.getMatrixFromQuaternion(orn)).reshape(3, 3)
    magnet = np.r_[sheet.layout.flaps[flap].magnet, 0.0]
    inward = -magnet / np.linalg.norm(magnet)
    sheet_axes = np.c_[inward, [0.0, 0.0, 1.0], np.cross(inward, [0.0, 0.0, 1.0])]
    flange_axes = np.c_[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]  # inward along z, normal along y
    rot = flange @ flange_axes @ sheet_axes.T
    origin = np.array(pos) + flange @ [0.0, 0.0, 0.155] - rot @ magnet
    c.resetBasePositionAndOrientation(sheet.body, origin.tolist(), quat_from_matrix(rot))
    c.resetBaseVelocity(sheet.body, [0, 0, 0], [0, 0, 0])
    for j in g.fingers:
        c.resetJointState(g.body, j, 0.003, 0.0)


def _episode(w: PybulletWorld) -> list[dict[str, np.ndarray]]:
    ticks = []

    def tick(dt: float = 1 / 60) -> None:
        w.advance(dt)
        ticks.append(_state(w))

    w.reset_episode(4)
    w.arms.command_velocity("chisel_arm", np.full(7, 0.05))
    w.arms.command_velocity("gripper_arm", np.full(7, -0.04))
    for _ in range(5):
        tick()
    sheet = w.sheet
    f = sheet.layout.flaps[2]
    c, s = np.cos(sheet.yaw), np.sin(sheet.yaw)
    edge = sheet.origin[:2] + np.array([[c, -s], [s, c]]) @ f.edge_point
    for _ in range(12):  # one-substep ticks pulling an edge up: bond releases
        w.c.applyExternalForce(sheet.body, 2, [0, 0, 30.0], [edge[0], edge[1], sheet.origin[2]], p.WORLD_FRAME)
        tick(w.h)
    w.arms.stop("chisel_arm")
    for _ in range(3):
        tick()
    w.c.resetJointState(sheet.body, 9, 0.0, 30.0)  # a held flap turning fast: a new map within the tick
    for _ in range(3):
        tick()
    sheet.release(np.flatnonzero(sheet.bonds.held))
    w.arms.stop("gripper_arm")
    for _ in range(2):
        tick()  # no bond left
    _hold_flap_in_gripper(w, 3)
    w.gripper.command(0.0, 0.5)  # a grasp of 0.8 N (2 mu F) on a sheet of its own mass (~0.06 kg)
    for _ in range(10):
        tick()  # the grasp, its settling and load checks
    w.arms.command_velocity("gripper_arm", np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    for _ in range(10):
        tick()  # swung: a slip
    return ticks


def test_the_tuned_loop_gives_the_reference_loops_bits_tick_by_tick():
    tuned = PybulletWorld(load_cell_config(CELL), SimClock())
    plain = PybulletWorld(load_cell_config(CELL), SimClock())
    plain.inner_loop = reference_loop
    made_at: list[int] = []
    try:
        assert tuned.inner_loop is physics_loop
        relinearize = type(tuned.sheet).relinearize

        def spy(sheet, k0, n, s):
            made_at.append(k0)
            return relinearize(sheet, k0, n, s)

        type(tuned.sheet).relinearize = spy
        try:
            a = _episode(tuned)
        finally:
            type(tuned.sheet).relinearize = relinearize
        b = _episode(plain)
        assert len(a) == len(b)
        for i, (ta, tb) in enumerate(zip(a, b, strict=True)):
            for key in ta:
                assert np.array_equal(ta[key], tb[key], equal_nan=True), f"tick {i}: {key}"
        assert tuned.signals.events == plain.signals.events
        kinds = [e["kind"] for e in tuned.signals.events]
        assert kinds.count("bond_release") == len(tuned.sheet.bonds)
        assert "grasp" in kinds and "gripper_slip" in kinds
        assert any(k > 0 for k in made_at)  # maps made within a tick (releases, the turning flap)
    finally:
        tuned.close()
        plain.close()


def test_a_held_sheet_keeps_the_fingers_apart_and_only_a_real_opening_lets_go():
    """The fingers close on the sheet and no further; a width command a hair above zero (a learned policy's
    wobble) squeezes on, one wider than the held width by OPENING opens the grasp."""
    from dpaftg_ctrl.drivers.sim.grasp import GRIP_FRICTION, OPENING

    w = PybulletWorld(load_cell_config(CELL), SimClock())
    try:
        w.reset_episode(4)
        w.sheet.release(np.flatnonzero(w.sheet.bonds.held))
        _hold_flap_in_gripper(w, 3)
        g = w.gripper
        g.command(0.0, 110.0)
        for _ in range(10):
            w.advance(1 / 60)
            if g.holding:
                break
        assert g.holding
        held = g.grip_width
        assert held > 0.0
        assert g.capacity == pytest.approx(2 * GRIP_FRICTION * 110.0)  # the commanded force sets the hold
        for width in (0.0, 0.002, held + 0.5 * OPENING):
            g.command(width, 110.0)
            w.advance(1 / 60)
            assert g.holding, width
            assert g.width() > held - 0.001  # the sheet between the fingers
        g.command(held + 2 * OPENING, 110.0)
        assert not g.holding
        assert "gripper_slip" not in [e["kind"] for e in w.signals.events]  # opened, not slipped
    finally:
        w.close()
