"""The physics loop: the substeps of one control tick, in two versions that give the same bits.

Every substep: the arms' impedance law (:meth:`Arms.substep`), the sheet's hinge torques and bond forces
(:meth:`Sheet.substep`), one ``stepSimulation``, then the F/T sample (:meth:`ChiselSim.sample`) and the grasp's
load check (:meth:`GripperSim.check_load`).

:func:`reference_loop` calls those methods, each readable on its own. :func:`physics_loop`, the one the world
runs, does the same work inline: it is the simulation's hot path (a tick is 17 physics steps at 1020 Hz, and
the Python around the pybullet calls costs as much as ``stepSimulation`` itself), so it reads each body once
per substep, keeps the tick's arrays in local names and leaves the rare paths (a new sheet map, a bond release)
to the rooms' own methods. tests/test_sim_loop.py holds the two equal tick by tick; a change to either is a
change to both.

Both take the world after ``Arms.plan_tick`` and ``Sheet.begin_tick`` (the tick's arm law, and the sheet's map
with the state it was made at) and return the tick's peak contact force on the chisel, as (squared magnitude,
world vector).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import pybullet as p

from dpaftg_ctrl.drivers.sim.arms import Arms, ArmTick
from dpaftg_ctrl.drivers.sim.bodies import GRAVITY
from dpaftg_ctrl.drivers.sim.client import PhysicsClient
from dpaftg_ctrl.drivers.sim.grasp import GripperSim
from dpaftg_ctrl.drivers.sim.sensing import ChiselSim
from dpaftg_ctrl.drivers.sim.sheet import MAP_HINGE2, MAP_ROTATION2, Sheet, SheetState

__all__ = ["Rooms", "TickPeak", "physics_loop", "reference_loop"]

TickPeak = tuple[float, tuple[float, float, float]]


class Rooms(Protocol):
    """The parts of the world a tick's substeps touch (``PybulletWorld`` is one)."""

    c: PhysicsClient
    arms: Arms
    sheet: Sheet
    chisel: ChiselSim | None
    gripper: GripperSim | None
    step_count: int


def reference_loop(world: Rooms, arms: ArmTick, s: SheetState, n: int) -> TickPeak:
    """The tick's ``n`` substeps through the rooms' own methods."""
    peak2, peak = 0.0, (0.0, 0.0, 0.0)
    for k in range(n):
        if arms.blocks:
            world.arms.substep(arms, k)
        world.sheet.substep(k, n)
        world.c.stepSimulation()
        world.step_count += 1
        if world.chisel is not None:
            f = world.chisel.sample(world.step_count)
            f2 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2]
            if f2 > peak2:
                peak2, peak = f2, f
        if world.gripper is not None:
            world.gripper.check_load()
    return peak2, peak


def physics_loop(world: Rooms, arms: ArmTick, s: SheetState, n: int) -> TickPeak:
    """The tick's ``n`` substeps, inline."""
    c, sheet, chisel, gripper = world.c, world.sheet, world.chisel, world.gripper
    law, offsets, tau, tau_lo, tau_hi, blocks = arms.law, arms.offsets, arms.tau, arms.tau_lo, arms.tau_hi, arms.blocks
    body, joints, plate_lift = sheet.body, sheet.flap_joints, sheet.plate_lift
    smap = sheet.map
    ft_cid = chisel.constraint if chisel is not None else None
    history = chisel.history if chisel is not None else None
    weight = chisel.mass * GRAVITY if chisel is not None else 0.0
    peak2, peak = 0.0, (0.0, 0.0, 0.0)
    last = sheet.last
    for k in range(n):
        # the arms: tau = law @ [q; qd] + offsets[k], clipped
        if blocks:
            joint_state: tuple[float, ...] = ()
            for arm_body, arm_joints, _, _ in blocks:
                arm_q, arm_qd, _, _ = zip(*c.getJointStates(arm_body, arm_joints), strict=True)
                joint_state += arm_q + arm_qd
            np.matmul(law, np.array(joint_state), out=tau)
            np.add(tau, offsets[k], out=tau)
            np.minimum(np.maximum(tau, tau_lo, out=tau), tau_hi, out=tau)
            forces = tau.tolist()
            for arm_body, arm_joints, i0, i1 in blocks:
                c.setJointMotorControlArray(arm_body, arm_joints, p.TORQUE_CONTROL, forces=forces[i0:i1])

        # the sheet: its state (substep 0's is the one its map was made at) as a deviation xi from the map's
        if k:
            q, qd, _, _ = zip(*c.getJointStates(body, joints), strict=False)
            pos, orn = c.getBasePositionAndOrientation(body)
            lin, ang = c.getBaseVelocity(body)
        else:
            q, qd, pos, orn, lin, ang = s
        dof, m = smap.dof, smap.m
        x0, y0, z0, w0 = smap.orn_inv
        x, y, z, w = orn  # the plate's small rotation since the map was made: 2 vec(orn * orn0^-1)
        sign = 2.0 if w * w0 - x * x0 - y * y0 - z * z0 >= 0 else -2.0
        th0 = sign * (w * x0 + x * w0 + y * z0 - z * y0)
        th1 = sign * (w * y0 - x * z0 + y * w0 + z * x0)
        th2 = sign * (w * z0 + x * y0 - y * x0 + z * w0)
        p0 = smap.p0
        xi = np.array((pos[0] - p0[0], pos[1] - p0[1], pos[2] - p0[2], th0, th1, th2, *q, *lin, *ang, *qd))
        dq = xi[6:dof]
        dq -= smap.q_lin
        if m and (th0 * th0 + th1 * th1 + th2 * th2 > MAP_ROTATION2 or (dq * dq) @ smap.weights > MAP_HINGE2):
            state = SheetState(q, qd, pos, orn, lin, ang)
            smap = sheet.relinearize(k, n, state)
            xi, _ = smap.deviation(state)
        # the map: generalized force, then the held bonds' forces and loads
        out = smap.gain @ xi
        out += smap.y_lin
        if m:
            load = smap.shear * np.hypot(out[dof:dof + m], out[dof + m:dof + 2 * m])
            load -= np.minimum(out[dof + 2 * m:], 0.0)
            last = (smap.idx, out, load)
            if sheet.settle > 0:
                sheet.settle -= 1
            elif np.count_nonzero(load > smap.strength):
                sheet.last = last
                out = sheet.release_overloaded(k, n, SheetState(q, qd, pos, orn, lin, ang), smap)
                smap, last = sheet.map, sheet.last
        else:
            last = None
        dof = smap.dof
        out[6:dof] += smap.hinge[k - smap.k0]
        f = out[:dof].tolist()
        c.setJointMotorControlArray(body, joints, p.TORQUE_CONTROL, forces=f[6:])
        c.applyExternalForce(body, -1, (f[0], f[1], f[2] + plate_lift), pos, p.WORLD_FRAME)
        c.applyExternalTorque(body, -1, (f[3], f[4], f[5]), p.WORLD_FRAME)

        c.stepSimulation()
        world.step_count += 1

        # the F/T sample and the tick's peak contact force
        if ft_cid is not None:
            ft = c.getConstraintState(ft_cid)
            history.append((world.step_count, ft))
            fz = ft[2] + weight
            f2 = ft[0] * ft[0] + ft[1] * ft[1] + fz * fz
            if f2 > peak2:
                peak2, peak = f2, (ft[0], ft[1], fz)
        if gripper is not None and gripper.grasp is not None:
            gripper.check_load()
    sheet.last = last
    return peak2, peak
