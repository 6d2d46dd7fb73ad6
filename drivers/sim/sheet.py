"""The sheet on its magnets: hinge springs, the bond set, and the linear map that applies both every substep.

The sheet is a centre plate plus one hinged flap per magnet. Its hinges are explicit springs,
``tau = -k (q - q0) - c qd - kc (2 q - q_left - q_right)``, their rest angle ``q0`` rising from 0 to
``release_curl`` once a flap's magnet has let go. Each magnet is a stiff spring-damper anchor at its flap's
magnet point x, ``F = -K_b (x - a) - D_b v``, applied to the sheet as a force: no solver rows (rigid point
constraints need many solver iterations to keep a release local, and share the load of redundant bonds
arbitrarily). A bond releases for good when ``max(tension, 0) + shear_factor |shear|`` exceeds its strength.

Both are linear in the sheet's state (plate position and rotation, hinge angles, their rates) about a given
state: with J the Jacobian of the magnet points, the generalized bond force is J^T F with
``F = F0 - K_b J dxi - D_b J dxi/dt``. One :class:`SheetMap` made at the start of each tick gives, with one
product per substep, the hinge torques, the plate's force and torque and every held bond's load. It is made
again on every release and whenever a held flap has turned 0.02 rad or the plate 0.01 rad since it was made.

An explicit spring is stable only while ``(omega h)^2 < 4``: the flaps' inertias are raised for their hinges
(bodies.build_sheet) and the plate's mass and inertia for its stiffest mode on the bonds (``omega h =
BOND_OMEGA_H``), with gravity on the added mass cancelled, so that the sheet weighs what it is. Once no
bond holds, at the end of that tick, the plate gets its own mass and inertia back: a sheet with ten times its
mass but its own weight would fall at g/10 and, flung off the grasp, slide ten times as far.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pybullet as p

from dpaftg_ctrl.config.simulation import BondConfig
from dpaftg_ctrl.drivers.sim.arms import step_column
from dpaftg_ctrl.drivers.sim.bodies import GRAVITY, build_sheet
from dpaftg_ctrl.drivers.sim.client import PhysicsClient
from dpaftg_ctrl.drivers.sim.workpiece import EpisodeDraw, Workpiece

__all__ = ["BOND_STIFFNESS", "BondSet", "Sheet", "SheetMap", "SheetState", "rot_z"]

# a 9 N bond stretches 0.22 mm before it lets go (at 20 kN/m the blade levers the still-held edge into the
# substrate: gouges)
BOND_STIFFNESS = 40000.0  # N/m
BOND_DAMPING = 6.0  # N s/m
BOND_OMEGA_H = 1.0  # the plate's stiffest mode on its bonds, omega * h: half the explicit limit of 2
CURL_RATE = 0.6  # rad/s: how fast a freed flap springs up to its curl
MAP_ROTATION2 = 1e-4  # the map is made again once the plate has turned 0.01 rad (squared) ...
MAP_HINGE2 = 4e-4  # ... or the held flaps' angles have moved 0.02 rad (sum of squares)

# the skew part of the magnet points' Jacobian: entry (axis, column) = sign * r[from]
_SKEW_ROWS = np.array([0, 0, 1, 1, 2, 2])
_SKEW_COLS = np.array([4, 5, 3, 5, 3, 4])
_SKEW_FROM = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGN = np.array([1.0, -1.0, -1.0, 1.0, 1.0, -1.0])
_BOND_GAINS = np.array([[-BOND_STIFFNESS], [-BOND_DAMPING]])  # on positions, on rates


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


class SheetState(NamedTuple):
    """The sheet's state as pybullet gives it: hinge angles and rates, plate pose and velocities."""

    q: tuple[float, ...]
    qd: tuple[float, ...]
    pos: tuple[float, float, float]
    orn: tuple[float, float, float, float]
    lin: tuple[float, float, float]
    ang: tuple[float, float, float]


class BondSet:
    """The magnets of one sheet as arrays (one entry per flap): drawn strength, fatigued strength, whether it
    still holds, its newest load and the kinematic constants that place its magnet point on the sheet."""

    def __init__(self, strengths: np.ndarray, anchors: np.ndarray, hinge: np.ndarray, axis: np.ndarray,
                 magnet: np.ndarray) -> None:
        n = len(strengths)
        self.strength = np.asarray(strengths, dtype=np.float64).copy()
        self.effective = self.strength.copy()
        self.held = np.ones(n, dtype=bool)
        self.released_at = np.full(n, np.nan)
        self.load = np.zeros(n)
        self.last_load = np.zeros(n)
        self.tension = np.zeros(n)
        self.anchor = anchors  # (n, 3) world: the magnet under each flap
        # the magnet point of flap i in the sheet (base) frame at hinge angle q: hinge + c3 + c1 cos q + c2 sin q
        # (Rodrigues about the hinge axis); its derivative along q is c2 cos q - c1 sin q
        m = magnet - hinge
        along = (axis * m).sum(axis=1, keepdims=True) * axis
        self.hinge = hinge
        self.c1 = m - along
        self.c2 = np.cross(axis, m)
        self.c3 = along
        self.index = np.arange(n)  # the held bonds; a new array whenever the set changes

    def __len__(self) -> int:
        return len(self.strength)

    @property
    def released(self) -> int:
        return len(self.held) - len(self.index)

    def release(self, i: int, t: float) -> None:
        self.held[i] = False
        self.released_at[i] = t
        self.load[i] = 0.0
        self.index = np.flatnonzero(self.held)

    def wear(self, cfg: BondConfig) -> None:
        """Once per tick: a fluctuating load above ``fatigue_threshold`` of a bond's strength wears it, down
        to ``fatigue_floor`` of its drawn strength."""
        if cfg.fatigue_rate > 0:
            wear = self.held & (self.load > cfg.fatigue_threshold * self.effective)
            if np.count_nonzero(wear):
                worn = self.effective - cfg.fatigue_rate * np.abs(self.load - self.last_load)
                self.effective = np.where(wear, np.maximum(worn, cfg.fatigue_floor * self.strength), self.effective)
        self.last_load = self.load.copy()


class _HeldBonds:
    """The parts of the sheet's map fixed by its set of held bonds (made again when the set changes)."""

    def __init__(self, b: BondSet, nf: int) -> None:
        self.index = b.index  # identity tells a changed set
        idx = b.index
        m = len(idx)
        self.idx, self.m, self.dof = idx, m, 6 + nf
        self.hinge_c3 = b.hinge[idx] + b.c3[idx]  # the first sum of the magnet point's expression
        self.c1, self.c2 = b.c1[idx], b.c2[idx]
        self.anchor = b.anchor[idx]
        self.jac_template = np.zeros((m, 3, self.dof))
        self.jac_template[:, :, 0:3] = np.eye(3)
        self.rows, self.cols = np.arange(m), 6 + idx
        self.weights = np.zeros(nf)  # 1 on held flaps: the map's validity counts their angles only
        self.weights[idx] = 1.0


@dataclass(eq=False, slots=True)
class SheetMap:
    """Hinge springs and held bonds as one affine map of the sheet's state, made at substep ``k0`` of a tick and
    not changed after: ``out = gain @ xi + y_lin``, xi = [plate displacement, plate rotation, hinge angle
    change, plate velocity, plate angular velocity, hinge rates] since the state it was made at. ``out`` holds
    the generalized force (plate force, plate torque, hinge torques less their rest springs), then the held
    bonds' forces by axis (every bond's x, every y, every z)."""

    k0: int
    dof: int  # 6 + flaps: the sheet's coordinates
    m: int  # held bonds
    idx: np.ndarray  # the held bonds (flap indices) it covers
    p0: tuple[float, float, float]  # the plate's position when made
    orn_inv: tuple[float, float, float, float]  # the inverse of its orientation then
    q_lin: np.ndarray  # the hinge angles then
    weights: np.ndarray  # 1 on held flaps
    gain: np.ndarray  # (dof + 3 m, 2 dof)
    y_lin: np.ndarray  # (dof + 3 m,)
    hinge: np.ndarray  # (n - k0, flaps): the rest springs' torques, row k - k0 for substep k
    strength: np.ndarray  # (m,): the held bonds' strengths
    shear: float  # the bond load's shear factor
    q0_end: np.ndarray  # the hinges' rest angles at the tick's end

    def deviation(self, s: SheetState) -> tuple[np.ndarray, float]:
        """xi of the state ``s``, and the square of the plate's rotation since the map was made."""
        x0, y0, z0, w0 = self.orn_inv
        x, y, z, w = s.orn  # the plate's small rotation since: 2 vec(orn * orn0^-1)
        sign = 2.0 if w * w0 - x * x0 - y * y0 - z * z0 >= 0 else -2.0
        th0 = sign * (w * x0 + x * w0 + y * z0 - z * y0)
        th1 = sign * (w * y0 - x * z0 + y * w0 + z * x0)
        th2 = sign * (w * z0 + x * y0 - y * x0 + z * w0)
        xi = np.array((s.pos[0] - self.p0[0], s.pos[1] - self.p0[1], s.pos[2] - self.p0[2], th0, th1, th2,
                       *s.q, *s.lin, *s.ang, *s.qd))
        xi[6:self.dof] -= self.q_lin
        return xi, th0 * th0 + th1 * th1 + th2 * th2

    def holds(self, xi: np.ndarray, rotation2: float) -> bool:
        """Whether the sheet is still close enough to where the map was made (always, without held bonds)."""
        dq = xi[6:self.dof]
        return not (self.m and (rotation2 > MAP_ROTATION2 or (dq * dq) @ self.weights > MAP_HINGE2))

    def evaluate(self, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(out, the held bonds' loads)."""
        out = self.gain @ xi + self.y_lin
        dof, m = self.dof, self.m
        fx, fy, fz = out[dof:dof + m], out[dof + m:dof + 2 * m], out[dof + 2 * m:]
        # load = max(tension, 0) + shear |F_xy|, tension = -F_z
        return out, self.shear * np.hypot(fx, fy) - np.minimum(fz, 0.0)


class Sheet:
    """One episode's sheet: its body, its bonds, its map. Built on its magnets above the substrate."""

    def __init__(self, c: PhysicsClient, workpiece: Workpiece, draw: EpisodeDraw, *, substrate: int,
                 substrate_center: tuple[float, float, float], arm_bodies: list[int], h: float, settle_steps: int,
                 now: Callable[[], float], event: Callable[..., None]) -> None:
        """``settle_steps``: physics steps before a load can release a bond (the start-up transients);
        ``now``, ``event``: the world's time and its task-event log."""
        self.c, self.h, self.workpiece, self.draw = c, h, workpiece, draw
        self.substrate, self.now, self.event = substrate, now, event
        self.settle = settle_steps
        wp = workpiece
        self.layout = wp.layout(draw.scale)
        self.surface_z = float(substrate_center[2])
        z_mid = self.surface_z + wp.sheet.standoff + wp.sheet.collision_thickness / 2
        self.origin = np.array([substrate_center[0] + draw.offset[0], substrate_center[1] + draw.offset[1], z_mid])
        self.yaw = draw.yaw
        built = build_sheet(c, self.layout, wp.sheet, self.origin, draw.yaw, dt=h)
        self.body, self.rest_z, self.mass = built.body, built.rest_z, built.mass
        # bonded flaps and the plate hang on the magnets, 1.5 mm above the substrate, and never touch it (their
        # resting contacts would be in every solve): a flap collides with it once free, the plate once its first
        # magnet has let go
        for j in range(-1, c.getNumJoints(self.body)):
            c.setCollisionFilterPair(self.body, substrate, j, -1, 0)
        self.plate_contact = False
        for arm in arm_bodies:  # the arms' links never reach the sheet: skip their pairs
            for j in range(c.getNumJoints(arm)):
                for k in range(-1, c.getNumJoints(self.body)):
                    c.setCollisionFilterPair(arm, self.body, j, k, 0)
        flaps = self.layout.flaps
        n = len(flaps)
        self.flap_joints = list(range(n))

        def lift(xy: np.ndarray) -> np.ndarray:  # sheet-frame 2-vectors -> (n, 3), z = 0 (the mid-plane)
            return np.c_[xy, np.zeros(len(xy))]

        magnets = lift(np.array([f.magnet for f in flaps]))
        anchors = np.c_[self.origin[:2] + magnets[:, :2] @ rot_z(draw.yaw).T, np.full(n, z_mid)]
        self.bonds = BondSet(draw.strengths, anchors, lift(np.array([f.hinge for f in flaps])),
                             lift(np.array([f.axis for f in flaps])), magnets)
        self.q0 = np.zeros(n)  # the hinges' rest angles: 0 while bonded, rising to the release curl once free
        self.q0_target = np.zeros(n)
        self.curling = False
        ring = np.eye(n)
        k, kc = wp.sheet.hinge_stiffness, wp.sheet.hinge_coupling
        self.hinge_matrix = k * ring + kc * (2 * ring - np.roll(ring, 1, axis=1) - np.roll(ring, -1, axis=1))
        self.hinge_block = np.stack([self.hinge_matrix, wp.sheet.hinge_damping * np.eye(n)], axis=1)
        self._held_bonds: _HeldBonds | None = None
        self.map: SheetMap | None = None
        # (bonds, out, loads) of the newest substep's map evaluation; None when no bond held
        self.last: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.plate_lift = self._raise_plate_inertia(magnets)  # N, upward at the plate's centre every step

    def _raise_plate_inertia(self, magnets: np.ndarray) -> float:
        """The plate's mass and inertia raised to what its stiffest mode on the bonds needs; returns the
        weight of the added mass."""
        info = self.c.getDynamicsInfo(self.body, -1)
        mass, inertia = float(info[0]), [float(v) for v in info[2]]
        self.plate_dynamics = (mass, inertia)  # the plate's own, restored once no bond holds (end_tick)
        scale = BOND_STIFFNESS * (self.h / BOND_OMEGA_H) ** 2
        x2, y2 = float(np.sum(magnets[:, 0] ** 2)), float(np.sum(magnets[:, 1] ** 2))
        need = [scale * y2, scale * x2, scale * (x2 + y2)]  # about the plate's x, y, z axes (COM at origin)
        new_mass = max(mass, scale * len(magnets))
        new_inertia = [max(a, b) for a, b in zip(inertia, need, strict=True)]
        self.c.changeDynamics(self.body, -1, mass=new_mass, localInertiaDiagonal=new_inertia)
        return (new_mass - mass) * GRAVITY

    # -- the map ----------------------------------------------------------------------------------
    def read_state(self) -> SheetState:
        c = self.c
        q, qd, _, _ = zip(*c.getJointStates(self.body, self.flap_joints), strict=False)
        pos, orn = c.getBasePositionAndOrientation(self.body)
        lin, ang = c.getBaseVelocity(self.body)
        return SheetState(q, qd, pos, orn, lin, ang)

    def _held(self) -> _HeldBonds:
        held = self._held_bonds
        if held is None or held.index is not self.bonds.index:
            held = self._held_bonds = _HeldBonds(self.bonds, len(self.q0))
        return held

    def relinearize(self, k0: int, n: int, s: SheetState) -> SheetMap:
        """The map about the state ``s`` of substep ``k0`` for the rest of an ``n``-substep tick; it becomes
        the sheet's map."""
        q = np.array(s.q)
        nf = len(q)
        bk = self._held()
        m, dof = bk.m, bk.dof
        rot = np.array(self.c.getMatrixFromQuaternion(s.orn)).reshape(3, 3)
        qi = q[bk.idx, None]
        cq, sq = np.cos(qi), np.sin(qi)
        r = (bk.hinge_c3 + bk.c1 * cq + bk.c2 * sq) @ rot.T  # the magnet points from the plate's origin
        t = (bk.c2 * cq - bk.c1 * sq) @ rot.T  # their derivatives along the hinge angles
        jac = bk.jac_template.copy()
        jac[:, _SKEW_ROWS, _SKEW_COLS] = r[:, _SKEW_FROM] * _SKEW_SIGN  # -[r]x: a small plate rotation th
        jac[bk.rows, :, bk.cols] = t  # moves x by th x r
        jac = jac.reshape(3 * m, dof)
        jtj = jac.T @ jac
        # the gain: [-K_b J^T J, -D_b J^T J] less the hinges' springs and dampers in the top rows, then the bond
        # forces by axis, [Fx of every held bond, Fy ..., Fz ...] = [-K_b J, -D_b J]
        gain = np.empty((dof + 3 * m, 2 * dof))
        top = gain[:dof].reshape(dof, 2, dof)  # [row, position or rate column, column]
        np.multiply(jtj[:, None, :], _BOND_GAINS, out=top)
        top[6:, :, 6:] -= self.hinge_block
        np.multiply(jac.reshape(m, 3, dof).transpose(1, 0, 2)[:, :, None, :], _BOND_GAINS,
                    out=gain[dof:].reshape(3, m, 2, dof))  # [axis, bond, position or rate column, column]
        f0 = -BOND_STIFFNESS * (np.asarray(s.pos) + r - bk.anchor)
        y_lin = np.empty(dof + 3 * m)  # [J^T F0; F0 by axis]
        np.matmul(jac.T, f0.reshape(-1), out=y_lin[:dof])
        y_lin[dof:].reshape(3, m)[:] = f0.T
        # the hinges' rest angles over the remaining substeps (a freed flap's rest angle rises to its curl)
        if self.curling:
            steps = step_column(n)[k0 + 1:]  # counted from the tick's start
            q0 = np.minimum(self.q0 + CURL_RATE * self.h * steps, self.q0_target)
            q0_end = q0[-1].copy()
            rest = q0 - q
        else:
            q0_end = self.q0
            rest = np.empty((n - k0, nf))
            rest[:] = self.q0 - q
        x, y, z, w = s.orn
        self.map = SheetMap(k0=k0, dof=dof, m=m, idx=bk.idx, p0=s.pos, orn_inv=(-x, -y, -z, w), q_lin=q,
                            weights=bk.weights, gain=gain, y_lin=y_lin, hinge=rest @ self.hinge_matrix.T,
                            strength=self.bonds.effective[bk.idx], shear=self.workpiece.bonds.shear_factor,
                            q0_end=q0_end)
        return self.map

    # -- a tick -----------------------------------------------------------------------------------
    def begin_tick(self, n: int) -> SheetState:
        """The map for an ``n``-substep tick, made at the sheet's state now (returned: substep 0's)."""
        s = self.read_state()
        self.relinearize(0, n, s)
        return s

    def substep(self, k: int, n: int) -> None:
        """Apply the hinge torques and bond forces for substep ``k`` of ``n``, releasing the bonds they
        overload (the plain version of what the physics loop does, see loop.py)."""
        s = self.read_state()
        smap = self.map
        xi, rotation2 = smap.deviation(s)
        if not smap.holds(xi, rotation2):
            smap = self.relinearize(k, n, s)
            xi, _ = smap.deviation(s)
        out, load = smap.evaluate(xi)
        if smap.m:
            self.last = (smap.idx, out, load)
            if self.settle > 0:
                self.settle -= 1
            elif (load > smap.strength).any():
                out = self.release_overloaded(k, n, s, smap)
        else:
            self.last = None
        self.apply(self.map, k, out, s.pos)

    def release_overloaded(self, k: int, n: int, s: SheetState, smap: SheetMap) -> np.ndarray:
        """The newest evaluation (``last``: ``smap`` at the state ``s`` of substep ``k``) overloads bonds:
        release them, make the map again at ``s`` and evaluate it, until it overloads none. Returns the
        output to apply (of the sheet's map now)."""
        while True:
            idx, _, load = self.last
            self.release(idx[load > smap.strength])
            smap = self.relinearize(k, n, s)
            out, load = smap.evaluate(smap.deviation(s)[0])
            if not smap.m:
                self.last = None
                return out
            self.last = (smap.idx, out, load)
            if not (load > smap.strength).any():
                return out

    def apply(self, smap: SheetMap, k: int, out: np.ndarray, pos: tuple[float, float, float]) -> None:
        """Apply a map's output for substep ``k``: hinge torques (with the rest springs), the plate's force
        (with the lift cancelling gravity on its added mass) and torque."""
        dof = smap.dof
        out[6:dof] += smap.hinge[k - smap.k0]
        f = out[:dof].tolist()
        self.c.setJointMotorControlArray(self.body, self.flap_joints, p.TORQUE_CONTROL, forces=f[6:])
        self.c.applyExternalForce(self.body, -1, (f[0], f[1], f[2] + self.plate_lift), pos, p.WORLD_FRAME)
        self.c.applyExternalTorque(self.body, -1, (f[3], f[4], f[5]), p.WORLD_FRAME)

    def store_loads(self) -> None:
        """The held bonds' tension and load of the newest evaluation into the bond set."""
        if self.last is None:
            return
        idx, out, load = self.last
        self.bonds.tension[idx] = -out[len(out) - len(load):]
        self.bonds.load[idx] = load

    def release(self, which: np.ndarray) -> None:
        """Release the bonds ``which`` (for good): a freed flap curls up and collides with the substrate, and
        so does the plate, which the magnets no longer all hold."""
        self.store_loads()
        t = self.now()
        for i in which.tolist():
            load = float(self.bonds.load[i])
            self.bonds.release(i, t)
            self.q0_target[i] = self.workpiece.sheet.release_curl
            self.c.setCollisionFilterPair(self.body, self.substrate, i, -1, 1)
            self.curling = True
            self.event("bond_release", bond=i, load=round(load, 3))
        if not self.plate_contact:
            self.c.setCollisionFilterPair(self.body, self.substrate, -1, -1, 1)
            self.plate_contact = True

    def end_tick(self) -> None:
        """After the tick's substeps: the bond loads of its last one, the hinges' rest angles at its end, the
        bonds' fatigue; once no bond holds, the plate's own mass and inertia."""
        self.store_loads()
        self.q0 = self.map.q0_end
        self.curling = bool(np.count_nonzero(self.q0 < self.q0_target))
        self.bonds.wear(self.workpiece.bonds)
        if self.plate_lift and not self.bonds.held.any():  # after the tick: the loops read the lift per tick
            mass, inertia = self.plate_dynamics
            self.c.changeDynamics(self.body, -1, mass=mass, localInertiaDiagonal=inertia)
            self.plate_lift = 0.0

    # -- what others read -------------------------------------------------------------------------
    def tensions(self) -> np.ndarray:
        """Tension (N, positive pulling the sheet off its magnet) of every bond; NaN where released."""
        return np.where(self.bonds.held, self.bonds.tension, np.nan)

    def pose(self) -> tuple[np.ndarray, float]:
        """(plate position, yaw) now."""
        pos, orn = self.c.getBasePositionAndOrientation(self.body)
        return np.array(pos), float(self.c.getEulerFromQuaternion(orn)[2])

    def lift_now(self) -> float:
        """How far the plate is above its rest height."""
        return float(self.c.getBasePositionAndOrientation(self.body)[0][2] - self.rest_z)
