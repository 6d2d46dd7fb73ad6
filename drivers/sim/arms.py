"""The arms: torque-controlled iiwa 7s, each under a joint impedance law that tracks its integrated velocity
command, as the real arm's joint impedance mode under FRI position commands.

    tau = K (q_cmd - q) + D (M + h D)^-1 M (qd_cmd - qd) + g        (clipped to the URDF's torque limits)

``g`` is Pinocchio's gravity torque plus the tool's weight, ``M`` the joint inertia with the tool. The damping
is implicit, evaluated with the velocity qd' the step leads to, (M + h D) qd' = M qd + h D qd_cmd: explicit, it
drives the counter-rotation of joints 3 and 5 (little inertia when they line up) into a growing 2-step
oscillation of the wrist. The spring is explicit, stable while sqrt(K / I) h < 2 (every mode of the arm at
>= 600 Hz): an implicit spring, (M + h D + h^2 K) qd' = ..., holds a steady load with only M (M + h S)^-1 K of
its stiffness (S = h K + D), a fifth of it for the light wrist, which then bends under a held sheet.

``g``, ``M`` and the damping matrix are evaluated once per control tick (:meth:`Arms.update_dynamics`). Within
a tick the command moves at the commanded velocity (or brakes at ``stop_decel`` while stopping), so the torque
is affine in the joint state, ``tau = law @ [q; qd] + offsets[k]`` at substep ``k``, with every arm stacked into
one block-diagonal ``law`` (:meth:`Arms.plan_tick`). :meth:`Arms.substep` applies it for one physics step.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Mapping, ValuesView
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as p

from dpaftg_ctrl.drivers.sim.bodies import GRAVITY, quat_from_matrix
from dpaftg_ctrl.drivers.sim.client import PhysicsClient
from dpaftg_ctrl.robot_model import RobotModel, urdf_path

__all__ = ["ArmSim", "ArmTick", "Arms"]


@functools.cache
def _pinocchio() -> Any:
    import pinocchio as pin

    return pin


@functools.cache
def step_column(n: int) -> np.ndarray:
    """The column [0, 1, .. n] (float, read-only)."""
    steps = np.arange(n + 1, dtype=np.float64)[:, None]
    steps.flags.writeable = False
    return steps


@dataclass
class ArmSim:
    """One simulated arm: its pybullet body, its law's gains and command, its newest measured state."""

    name: str
    body: int
    joints: list[int]
    links: dict[str, int]  # link name -> pybullet link index
    model: RobotModel
    stiffness: np.ndarray  # K (diagonal)
    damping: np.ndarray  # D (diagonal)
    tau_max: np.ndarray
    qd_max: np.ndarray
    q_home: np.ndarray
    q: np.ndarray = field(default_factory=lambda: np.zeros(7))
    qd: np.ndarray = field(default_factory=lambda: np.zeros(7))
    tau: np.ndarray = field(default_factory=lambda: np.zeros(7))  # applied in the newest physics step
    q_cmd: np.ndarray = field(default_factory=lambda: np.zeros(7))
    qd_cmd: np.ndarray = field(default_factory=lambda: np.zeros(7))
    q_cmd_next: np.ndarray = field(default_factory=lambda: np.zeros(7))  # the command at the planned tick's end
    qd_cmd_next: np.ndarray = field(default_factory=lambda: np.zeros(7))
    stopping: bool = False
    stop_decel: float = 4.0  # rad/s^2 while stopping
    payload_mass: float = 0.0  # the tool on the arm
    payload_frame: str = "iiwa_flange"
    payload_id: int = -1  # the payload frame's index in the model
    payload_weight: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the tool's weight, base axes
    gravity_tau: np.ndarray = field(default_factory=lambda: np.zeros(7))  # g
    implicit_damping: np.ndarray = field(default_factory=lambda: np.zeros((7, 7)))  # D (M + h D)^-1 M

    def __post_init__(self) -> None:
        self.tau_min = -self.tau_max
        self.upper = np.triu(np.ones((len(self.tau_max), len(self.tau_max)), dtype=bool))

    def carry(self, mass: float, frame: str) -> None:
        """The arm holds a tool of ``mass`` at ``frame``: compensated in ``g`` and in ``M``."""
        self.payload_mass = mass
        self.payload_frame = frame
        self.payload_id = self.model.frame_id(frame)
        self.payload_weight = self.model.base[:3, :3].T @ np.array([0.0, 0.0, mass * GRAVITY])


@dataclass
class ArmTick:
    """Every arm's law for the next ``n`` substeps: ``tau = law @ x + offsets[k]``, clipped to
    [``tau_lo``, ``tau_hi``], with ``x = [q_1; qd_1; q_2; qd_2 ...]`` read at substep ``k``."""

    law: np.ndarray  # (dof, 2 dof), one block per arm
    offsets: np.ndarray  # (n, dof)
    tau_lo: np.ndarray
    tau_hi: np.ndarray
    tau: np.ndarray  # (dof,): the torques of the newest substep
    blocks: list[tuple[int, list[int], int, int]]  # (body, joints, first, end) of every arm in tau


class Arms(Mapping[str, ArmSim]):
    """The simulated arms of the cell, by name, and their impedance law."""

    def __init__(self, c: PhysicsClient, robots: list[Any], h: float) -> None:
        """``robots``: the cell's pybullet robot configs, in order (loaded by :meth:`load`); ``h``: the
        physics step."""
        self.c = c
        self.h = h
        self._configs = list(robots)
        self._arms: dict[str, ArmSim] = {}
        self.blocks: list[tuple[int, list[int], int, int]] = []  # (body, joints, first, end) in the stacked law
        self._ticks: dict[int, tuple[ArmTick, list[tuple[ArmSim, np.ndarray, np.ndarray]]]] = {}
        self._lhs, self._rhs = np.zeros((0, 0, 0)), np.zeros((0, 0, 0))  # M + h D and M, per arm

    # -- the mapping ------------------------------------------------------------------------------
    def __getitem__(self, name: str) -> ArmSim:
        return self._arms[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._arms)

    def __len__(self) -> int:
        return len(self._arms)

    def values(self) -> ValuesView[ArmSim]:
        """The arms in the cell's order."""
        return self._arms.values()

    # -- the scene --------------------------------------------------------------------------------
    def load(self) -> None:
        """Load every arm's URDF into the (reset) scene; arms loaded before keep their ArmSim (the devices
        hold it) and get the new body."""
        c = self.c
        for rc in self._configs:
            base = rc.base_pose.matrix()
            body = c.loadURDF(str(urdf_path(rc.model)), basePosition=base[:3, 3].tolist(),
                              baseOrientation=quat_from_matrix(base[:3, :3]), useFixedBase=True,
                              flags=p.URDF_USE_INERTIA_FROM_FILE)
            joints, links = [], {}
            for j in range(c.getNumJoints(body)):
                info = c.getJointInfo(body, j)
                links[info[12].decode()] = j
                if info[2] == p.JOINT_REVOLUTE:
                    joints.append(j)
            arm = self._arms.get(rc.name)
            if arm is None:
                model = rc.robot_model()
                if len(joints) != model.dof:
                    raise ValueError(f"{rc.name}: URDF has {len(joints)} revolute joints, the model {model.dof}")
                q0 = np.array(rc.initial_q if rc.initial_q is not None else np.zeros(model.dof), dtype=np.float64)
                arm = ArmSim(rc.name, body, joints, links, model, np.array(rc.joint_stiffness, dtype=np.float64),
                             np.array(rc.joint_damping, dtype=np.float64), model.limits.tau_max.copy(),
                             model.limits.qd_max.copy(), q0)
                self._arms[rc.name] = arm
            arm.body, arm.joints, arm.links = body, joints, links
            c.setJointMotorControlArray(body, joints, p.VELOCITY_CONTROL, forces=[0.0] * len(joints))
            for j in range(-1, c.getNumJoints(body)):
                c.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)
        self.blocks, i0 = [], 0
        for arm in self._arms.values():
            self.blocks.append((arm.body, arm.joints, i0, i0 + len(arm.joints)))
            i0 += len(arm.joints)
        if len(self._lhs) != len(self._arms):
            dof = len(next(iter(self._arms.values())).joints) if self._arms else 0
            self._lhs, self._rhs = np.zeros((len(self._arms), dof, dof)), np.zeros((len(self._arms), dof, dof))

    def attach_tool(self, name: str, link_name: str, body: int, mass: float) -> int:
        """Fix ``body`` (its frame at the arm's ``link_name``) to the arm; the arm then carries ``mass`` there.
        Returns the fixed constraint (its load is what the flange carries)."""
        c = self.c
        arm = self._arms[name]
        link = arm.links[link_name]
        pos, orn = c.getLinkState(arm.body, link, computeForwardKinematics=True)[4:6]
        c.resetBasePositionAndOrientation(body, pos, orn)
        cid = c.createConstraint(arm.body, link, body, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0])
        c.changeConstraint(cid, maxForce=1e5)
        for j in range(-1, c.getNumJoints(arm.body)):
            for k in range(-1, c.getNumJoints(body)):
                c.setCollisionFilterPair(arm.body, body, j, k, 0)
        arm.carry(mass, link_name)
        return cid

    def place_tool(self, name: str, link_name: str, body: int) -> None:
        """Put a tool body back at its link, at rest (after the arm was moved without stepping)."""
        arm = self._arms[name]
        pos, orn = self.c.getLinkState(arm.body, arm.links[link_name], computeForwardKinematics=True)[4:6]
        self.c.resetBasePositionAndOrientation(body, pos, orn)
        self.c.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])

    def home(self) -> None:
        """Every arm at its home posture, at rest, commanded to stay there."""
        for arm in self._arms.values():
            for j, qj in zip(arm.joints, arm.q_home, strict=True):
                self.c.resetJointState(arm.body, j, float(qj), 0.0)
            arm.q_cmd = arm.q_home.copy()
            arm.qd_cmd = np.zeros(arm.model.dof)
            arm.stopping = False
            arm.q, arm.qd = arm.q_home.copy(), np.zeros(arm.model.dof)
        self.update_dynamics()

    # -- commands ---------------------------------------------------------------------------------
    def command_velocity(self, name: str, qd: np.ndarray) -> None:
        arm = self._arms[name]
        arm.qd_cmd = np.asarray(qd, dtype=np.float64).copy()
        arm.stopping = False

    def stop(self, name: str) -> None:
        self._arms[name].stopping = True

    # -- the law ----------------------------------------------------------------------------------
    def read(self, arm: ArmSim) -> None:
        """The arm's joint state after the newest physics step (what its device reports)."""
        q, qd, _, _ = zip(*self.c.getJointStates(arm.body, arm.joints), strict=True)
        arm.q = np.array(q)
        arm.qd = np.array(qd)

    def update_dynamics(self) -> None:
        """Every arm's ``g`` and implicit damping matrix at its newest state (one stacked solve)."""
        arms = list(self._arms.values())
        if not arms:
            return
        pin = _pinocchio()
        for i, arm in enumerate(arms):
            model = arm.model
            g = model.gravity(arm.q)
            mass = pin.crba(model.model, model.data, arm.q)
            mass = np.where(arm.upper, mass, mass.T)  # crba fills the upper triangle
            if arm.payload_mass > 0:
                jac = pin.computeFrameJacobian(model.model, model.data, arm.q, arm.payload_id,
                                               pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]  # in the base axes
                g = g + jac.T @ arm.payload_weight
                mass = mass + arm.payload_mass * (jac.T @ jac)
            arm.gravity_tau = g
            self._lhs[i] = mass + np.diag(self.h * arm.damping)
            self._rhs[i] = mass
        solved = np.linalg.solve(self._lhs, self._rhs)  # (M + h D)^-1 M, per arm
        for i, arm in enumerate(arms):
            arm.implicit_damping = arm.damping[:, None] * solved[i]

    def plan_tick(self, n: int) -> ArmTick:
        """The law of every arm for the next ``n`` substeps (its arrays are kept from tick to tick)."""
        entry = self._ticks.get(n)
        if entry is None:
            entry = self._ticks[n] = self._tick_arrays(n)
        tick, views = entry
        tick.blocks = self.blocks
        for arm, damping_block, arm_offsets in views:
            np.negative(arm.implicit_damping, out=damping_block)
            self._plan_arm(arm, n, arm_offsets)
        return tick

    def _tick_arrays(self, n: int) -> tuple[ArmTick, list[tuple[ArmSim, np.ndarray, np.ndarray]]]:
        """The stacked law's arrays for ``n`` substeps, with every arm's damping block and offset columns."""
        arms = list(self._arms.values())
        dof = sum(len(arm.joints) for arm in arms)
        law, offsets = np.zeros((dof, 2 * dof)), np.zeros((n, dof))
        views, i0 = [], 0
        for arm in arms:
            d = len(arm.joints)
            block = law[i0:i0 + d, 2 * i0:2 * (i0 + d)]
            block[:, :d] = -np.diag(arm.stiffness)
            views.append((arm, block[:, d:], offsets[:, i0:i0 + d]))
            i0 += d
        lo = np.concatenate([arm.tau_min for arm in arms]) if arms else np.zeros(0)
        hi = np.concatenate([arm.tau_max for arm in arms]) if arms else np.zeros(0)
        return ArmTick(law, offsets, lo, hi, np.zeros(dof), self.blocks), views

    def _plan_arm(self, arm: ArmSim, n: int, offsets: np.ndarray) -> None:
        """One arm's torque offsets for the next ``n`` substeps (written into ``offsets``, n rows): the command
        moves at its velocity (or brakes while stopping), within the joint limits,
        offset[k] = K q_cmd[k] + D (M + h D)^-1 M qd_cmd[k] + g."""
        h = self.h
        qd0 = arm.qd_cmd
        steps = step_column(n)
        if arm.stopping:
            qd = np.sign(qd0) * np.maximum(np.abs(qd0) - arm.stop_decel * h * steps, 0.0)
            travel = np.vstack([np.zeros(len(qd0)), np.cumsum(qd[1:], axis=0) * h])
        else:
            qd0 = np.ascontiguousarray(qd0, dtype=np.float64)
            qd = np.broadcast_to(qd0, (n + 1, len(qd0)))
            travel = steps * (h * qd0)
        # the command moves monotonically per joint within a tick: clipping the sum = clipping every step
        lim = arm.model.limits
        q = np.minimum(np.maximum(arm.q_cmd + travel, lim.q_min), lim.q_max)
        np.add(q[:n] * arm.stiffness, qd[:n] @ arm.implicit_damping.T, out=offsets)
        offsets += arm.gravity_tau
        arm.q_cmd_next = q[n].copy()
        arm.qd_cmd_next = qd[n].copy() if arm.stopping else qd0  # not stopping: the command holds

    def substep(self, tick: ArmTick, k: int) -> None:
        """Read every arm and apply its law for substep ``k`` of ``tick`` (the plain version of what the
        physics loop does, see loop.py)."""
        x: list[float] = []
        for arm in self._arms.values():
            q, qd, _, _ = zip(*self.c.getJointStates(arm.body, arm.joints), strict=True)
            x += [*q, *qd]
        tau = np.clip(tick.law @ np.array(x) + tick.offsets[k], tick.tau_lo, tick.tau_hi)
        tick.tau[:] = tau
        for body, joints, i0, i1 in tick.blocks:
            self.c.setJointMotorControlArray(body, joints, p.TORQUE_CONTROL, forces=tau[i0:i1].tolist())

    def end_tick(self, tick: ArmTick) -> None:
        """After the tick's substeps: the commands at its end, the torques and joint states of its last step,
        the dynamics at the new state."""
        for arm, (_, _, i0, i1) in zip(self._arms.values(), tick.blocks, strict=True):
            arm.q_cmd, arm.qd_cmd = arm.q_cmd_next, arm.qd_cmd_next
            arm.tau = tick.tau[i0:i1].copy()
            self.read(arm)
        self.update_dynamics()
