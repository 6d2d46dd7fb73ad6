"""The world's hot path keeps state between ticks (buffers, the held bonds' constants, the arms' law blocks):
none of it may leak from one episode, tick length or held set into the next."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.drivers.sim.world import PybulletWorld

CELL = Path(__file__).resolve().parents[1] / "configs" / "cells" / "sim_pair.yaml"


def _world() -> PybulletWorld:
    return PybulletWorld(load_cell_config(CELL), SimClock())


def _pull(w: PybulletWorld, flap: int, force: float, steps: int) -> None:
    """Pull a flap's outer edge up for ``steps`` single physics steps (one-substep ticks)."""
    f = w.sheet.layout.flaps[flap]
    c, s = np.cos(w.sheet.yaw), np.sin(w.sheet.yaw)
    xy = w.sheet.origin[:2] + np.array([[c, -s], [s, c]]) @ f.edge_point
    for _ in range(steps):
        w.c.applyExternalForce(w.sheet.body, flap, [0, 0, force], [xy[0], xy[1], w.sheet.origin[2]],
                               p.WORLD_FRAME)
        w.advance(w.h)


def _episode(w: PybulletWorld, seed: int, qd: float) -> list[np.ndarray]:
    """A short episode through both tick lengths, releases included; the full state after every tick."""
    w.reset_episode(seed)
    out = []
    for name in w.arms:
        w.arms.command_velocity(name, np.full(7, qd))
    for i in range(12):
        if i == 4:
            _pull(w, 2, 40.0, 30)  # releases bonds: the held set and the map's constants change
        if i == 8:
            w.arms.stop("chisel_arm")
        w.advance(1 / 60)
        arms = [np.concatenate([a.q, a.qd, a.tau, a.gravity_tau, a.implicit_damping.ravel()])
                for a in w.arms.values()]
        out.append(np.concatenate([*arms, w.sheet.tensions(), w.sheet.bonds.load, w.chisel.wrench_world,
                                   [w.signals.sheet_lift]]))
    return out


def test_an_episode_after_others_is_bit_identical_to_it_alone():
    alone = _world()
    later = _world()
    try:
        ref = _episode(alone, 4, 0.05)
        assert alone.sheet.bonds.released > 0  # the pull did release: the held-set paths ran
        _episode(later, 1, -0.08)  # another draw, other commands, other releases
        again = _episode(later, 4, 0.05)
        for a, b in zip(ref, again, strict=True):
            np.testing.assert_array_equal(a, b)  # NaN where released, in the same places
    finally:
        alone.close()
        later.close()


def test_a_tick_result_is_not_overwritten_by_the_next_tick():
    w = _world()
    try:
        arm = w.arms["chisel_arm"]
        w.arms.command_velocity("chisel_arm", np.full(7, 0.2))
        w.advance(1 / 60)
        tau, q, damping = arm.tau, arm.q, arm.implicit_damping
        kept = tau.copy(), q.copy(), damping.copy()
        w.arms.command_velocity("chisel_arm", np.full(7, -0.2))
        for _ in range(3):
            w.advance(1 / 60)
        assert not np.array_equal(arm.tau, kept[0])
        for now, before in zip((tau, q, damping), kept, strict=True):
            np.testing.assert_array_equal(now, before)  # the loop's buffers are copied out, not handed out
    finally:
        w.close()


def test_the_sheet_map_follows_the_held_bonds():
    w = _world()
    try:
        w.advance(1 / 60)
        assert np.array_equal(w.sheet.map.idx, np.flatnonzero(w.sheet.bonds.held))
        _pull(w, 5, 15.0, 20)  # releases one bond of this draw
        w.advance(1 / 60)
        held = np.flatnonzero(w.sheet.bonds.held)
        assert 0 < len(held) < len(w.sheet.bonds)
        assert np.array_equal(w.sheet.map.idx, held)
        t = w.sheet.tensions()
        assert np.isnan(t[~w.sheet.bonds.held]).all() and np.isfinite(t[w.sheet.bonds.held]).all()
    finally:
        w.close()
