"""The simulated cell: one PyBullet world shared by the sim devices of a cell.

Physics at ``simulation.physics_hz`` in fixed substeps. Each arm is torque-controlled by a joint impedance law
tracking its integrated joint-velocity command, with gravity (and tool-load) compensation, as the real iiwa's
joint impedance mode under FRI position commands. The sheet is a centre plate plus one hinged flap per magnet
with explicit spring torques; each magnet is a stiff spring-damper anchor whose force is applied to the sheet
(no solver rows), switched off for good once its load exceeds its strength. The world registers itself in the
device context as ``stepper`` (advance), ``task_context`` (what a human demonstrator sees), ``task_hidden``
(bond strengths, for records only), ``episode_reset`` and ``task_signals``.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as p

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.drivers.sim.bodies import (
    build_chisel,
    build_gripper,
    build_sheet,
    build_substrate,
)
from dpaftg_ctrl.drivers.sim.signals import TaskSignals
from dpaftg_ctrl.drivers.sim.workpiece import EpisodeDraw, Workpiece, resolve_workpiece
from dpaftg_ctrl.robot_model import RobotModel, urdf_path

__all__ = ["PybulletWorld", "get_world"]

log = logging.getLogger(__name__)

GRAVITY = 9.81
SETTLE_TIME = 0.04  # s after a (re)build or a grasp before loads count (constraint start-up transients)
# magnet bonds: a spring-damper anchor per magnet, an applied force on the sheet. A 9 N bond stretches 0.22 mm
# before it lets go (at 20 kN/m, 0.45 mm, the blade levered the still-held edge into the substrate: gouges)
BOND_STIFFNESS = 40000.0  # N/m
BOND_DAMPING = 6.0  # N s/m
BOND_OMEGA_H = 1.0  # the plate's stiffest mode on its bonds, omega * h, kept at half the explicit limit of 2
# contact points are made within this distance (Bullet's 0.02 m kept the resting pairs of the plate and flaps
# with the substrate, 1.5 mm apart, and of the tools near the sheet in every solve)
CONTACT_THRESHOLD = 0.005  # m
CURL_RATE = 0.6  # rad/s: how fast a freed flap springs up to its curl
GRIP_FRICTION = 0.8  # pad friction of the friction-grasp model


class FastClient:
    """pybullet bound to one physics client; each function is bound once (pybullet_utils' BulletClient
    re-binds on every call, which cost ~50 us per physics step here)."""

    def __init__(self, mode: int) -> None:
        self.client = p.connect(mode)
        if self.client < 0:
            raise RuntimeError("pybullet: cannot open a physics client")

    def __getattr__(self, name: str) -> Any:
        fn = getattr(p, name)
        if not callable(fn) or name in ("connect",):
            return fn
        # every pybullet function defaults to client 0: for that client the plain function is the bound one
        # (the keyword costs ~0.15 us a call, a dozen calls per physics step)
        bound = fn if self.client == 0 else functools.partial(fn, physicsClientId=self.client)
        setattr(self, name, bound)
        return bound


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


@dataclass
class ArmSim:
    name: str
    body: int
    joints: list[int]
    links: dict[str, int]
    model: RobotModel
    stiffness: np.ndarray
    damping: np.ndarray
    tau_max: np.ndarray
    qd_max: np.ndarray
    q_home: np.ndarray
    q: np.ndarray = field(default_factory=lambda: np.zeros(7))
    qd: np.ndarray = field(default_factory=lambda: np.zeros(7))
    tau: np.ndarray = field(default_factory=lambda: np.zeros(7))
    q_cmd: np.ndarray = field(default_factory=lambda: np.zeros(7))
    qd_cmd: np.ndarray = field(default_factory=lambda: np.zeros(7))
    stopping: bool = False
    payload_mass: float = 0.0
    payload_frame: str = "iiwa_flange"
    payload_id: int = -1
    gravity_tau: np.ndarray = field(default_factory=lambda: np.zeros(7))
    implicit_damping: np.ndarray = field(default_factory=lambda: np.zeros((7, 7)))  # D (M + h D)^-1 M
    payload_up: tuple[float, np.ndarray] | None = None  # (payload mass, its weight in the base axes)
    step_damping: tuple[float, np.ndarray, np.ndarray] | None = None  # (h, diag(h D), D as a column)
    gravity_set: bool = False  # the model's gravity vector is set (by RobotModel.gravity)
    q_cmd_next: np.ndarray = field(default_factory=lambda: np.zeros(7))  # the command at the tick's end
    qd_cmd_next: np.ndarray = field(default_factory=lambda: np.zeros(7))
    stop_decel: float = 4.0  # rad/s^2 while stopping

    def __post_init__(self) -> None:
        self.tau_min = -self.tau_max
        self.upper = np.triu(np.ones((len(self.tau_max), len(self.tau_max)), dtype=bool))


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
        self.peak_load = np.zeros(n)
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
        self.index = np.arange(n)

    def __len__(self) -> int:
        return len(self.strength)

    @property
    def released(self) -> int:
        return len(self.held) - len(self.index)  # index: the held bonds

    def release(self, i: int, t: float) -> None:
        self.held[i] = False
        self.released_at[i] = t
        self.load[i] = 0.0
        self.index = np.flatnonzero(self.held)


class _BondConstants:
    """The parts of the sheet's linearization fixed by its set of held bonds (see _linearize_sheet)."""

    def __init__(self, b: BondSet, hinge_matrix: np.ndarray, hinge_c: float) -> None:
        nf = len(hinge_matrix)
        self.bonds = b
        self.index = b.index  # BondSet.release replaces the array: identity tells a changed set
        idx = b.index
        m = len(idx)
        self.idx, self.m, self.dof = idx, m, 6 + nf
        self.hinge_c3 = b.hinge[idx] + b.c3[idx]  # the first sum of the magnet point's expression
        self.c1, self.c2 = b.c1[idx], b.c2[idx]
        self.anchor = b.anchor[idx]
        self.jac_template = np.zeros((m, 3, self.dof))
        self.jac_template[:, :, 0:3] = np.eye(3)
        self.rows, self.cols = np.arange(m), 6 + idx
        dof = self.dof
        self.gain = np.zeros((dof + 3 * m, 2 * dof))
        self.gain_top = self.gain[:dof].reshape(dof, 2, dof)  # [row, position or rate column, column]
        self.gain_hinges = self.gain_top[6:, :, 6:]
        self.gain_bonds = self.gain[dof:].reshape(3, m, 2, dof)  # [axis, bond, position or rate column, column]
        self.hinge_block = np.stack([hinge_matrix, hinge_c * np.eye(nf)], axis=1)  # springs, dampers
        self.held = np.zeros(nf)
        self.held[idx] = 1.0


# the skew part of the magnet points' Jacobian: entry (axis, column) = sign * r[from]
_SKEW_ROWS = np.array([0, 0, 1, 1, 2, 2])
_SKEW_COLS = np.array([4, 5, 3, 5, 3, 4])
_SKEW_FROM = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGN = np.array([1.0, -1.0, -1.0, 1.0, 1.0, -1.0])
_BOND_GAINS = np.array([[-BOND_STIFFNESS], [-BOND_DAMPING]])  # on positions, on rates


@functools.cache
def _pinocchio() -> Any:
    import pinocchio as pin

    return pin


class PybulletWorld:
    """Build with :func:`get_world` from a device context (one world per cell)."""

    def __init__(self, cell: CellConfig, clock: SimClock, workpiece: Workpiece | None = None) -> None:
        sim = cell.simulation
        if sim is None:
            raise ValueError(f"cell '{cell.name}': pybullet devices need a 'simulation' section")
        if not isinstance(clock, SimClock):
            raise TypeError("the PyBullet world needs a SimClock (simulated time)")
        self.cell = cell
        self.sim = sim
        self.clock = clock
        self.workpiece = workpiece if workpiece is not None else resolve_workpiece(None, sim)
        self.h = 1.0 / sim.physics_hz
        self.step_count = 0
        self.sample_hooks: list[Callable[[], None]] = []  # devices measuring at the end of each advance
        self.sample_epoch = 0  # bumped when the state jumps without a step (a reset): cached samples are void
        self._t0 = clock.now()
        mode = p.GUI if sim.gui else p.DIRECT
        self.c = FastClient(mode)
        self.arms: dict[str, ArmSim] = {}
        self.chisel = None
        self.chisel_arm: str | None = None
        self.ft_constraint: int | None = None
        self.gripper = None
        self.gripper_arm: str | None = None
        self.gripper_max_width = 0.0
        self.gripper_max_force = 0.0
        self.sheet = None
        self.gripper_target = self.gripper_max_width if self.gripper else 0.0
        self.gripper_force_cmd = 40.0
        self.grasp: int | None = None
        self.grasp_capacity = 0.0
        self.grasp_link = -1
        self.regrasp_blocked = False
        self.ft_world = np.zeros(6)  # newest flange load of the tool, world axes, noise-free
        self.ft_world_force = np.zeros(3)
        substeps = max(1, round(sim.physics_hz / cell.rates.control_hz))
        # (step, the tool's flange load in world axes) of every physics step: the F/T's native-rate samples
        self.ft_history: deque[tuple[int, tuple[float, ...]]] = deque(maxlen=4 * substeps)
        self.episode_seed = sim.seed
        self.rng = np.random.default_rng(sim.seed)
        self.bonds = BondSet(np.zeros(0), *(np.zeros((0, 3)),) * 4)
        self.signals = TaskSignals()
        self.draw: EpisodeDraw | None = None
        self._settle = 0
        self._grasp_settle = 0
        self.settle_steps = max(1, round(SETTLE_TIME / self.h))
        self._arm_buffers: dict[tuple, tuple[Any, ...]] = {}
        self._steps_cache: dict[int, np.ndarray] = {}
        self._solve_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._bond_consts: _BondConstants | None = None
        self._tool_weight: np.ndarray | None = None  # the chisel's weight on the F/T, world axes
        self.reset_episode(sim.seed)

    def _build_scene(self) -> None:
        """(Re)build every body from scratch, so that an episode depends on its seed only, not on the
        solver and contact caches left by the episodes before it."""
        c = self.c
        sim, cell = self.sim, self.cell
        c.resetSimulation()
        c.setGravity(0, 0, -GRAVITY)
        c.setPhysicsEngineParameter(fixedTimeStep=self.h, numSolverIterations=sim.solver_iterations,
                                    deterministicOverlappingPairs=1, numSubSteps=0,
                                    contactBreakingThreshold=CONTACT_THRESHOLD)
        self.substrate = build_substrate(c, sim.substrate_center, sim.substrate_size)
        self.surface_z = float(sim.substrate_center[2])
        for rc in cell.robots:
            if rc.type == "pybullet":
                arm = self._load_arm(rc)
                if rc.name in self.arms:  # devices hold the ArmSim: update it in place
                    old = self.arms[rc.name]
                    old.body, old.joints, old.links = arm.body, arm.joints, arm.links
                else:
                    self.arms[rc.name] = arm
        sensors = [f for f in cell.force_sensors if f.type == "pybullet"]
        chisel_arms = {f.robot for f in sensors} | {r.name for r in cell.robots
                                                    if r.type == "pybullet" and r.tool_frame == "chisel_tip"}
        if chisel_arms:
            self.chisel_arm = sorted(chisel_arms, key=lambda n: list(self.arms).index(n))[0]
            self._attach_chisel(self.chisel_arm)
        grippers = [g for g in cell.grippers if g.type == "pybullet"]
        if grippers:
            g = grippers[0]
            self.gripper_arm = g.robot
            self.gripper_max_width = g.max_width
            self.gripper_max_force = g.max_force
            self._attach_gripper(g.robot, g.max_width)
        self.grasp = None
        self.sheet = None
        self.bonds = BondSet(np.zeros(0), *(np.zeros((0, 3)),) * 4)

    # -- construction -----------------------------------------------------------------------------
    def _load_arm(self, rc: Any) -> ArmSim:
        c = self.c
        base = rc.base_pose.matrix()
        quat = _quat(base[:3, :3])
        body = c.loadURDF(str(urdf_path(rc.model)), basePosition=base[:3, 3].tolist(), baseOrientation=quat,
                          useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE)
        joints, links = [], {}
        for j in range(c.getNumJoints(body)):
            info = c.getJointInfo(body, j)
            links[info[12].decode()] = j
            if info[2] == p.JOINT_REVOLUTE:
                joints.append(j)
        model = RobotModel(base, rc.model)
        if len(joints) != model.dof:
            raise ValueError(f"{rc.name}: URDF has {len(joints)} revolute joints, the model {model.dof}")
        c.setJointMotorControlArray(body, joints, p.VELOCITY_CONTROL, forces=[0.0] * len(joints))
        for j in range(-1, c.getNumJoints(body)):
            c.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)
        q0 = np.array(rc.initial_q if rc.initial_q is not None else np.zeros(model.dof), dtype=np.float64)
        return ArmSim(rc.name, body, joints, links, model, np.array(rc.joint_stiffness, dtype=np.float64),
                      np.array(rc.joint_damping, dtype=np.float64), model.limits.tau_max.copy(),
                      model.limits.qd_max.copy(), q0)

    def _attach(self, arm: ArmSim, link_name: str, body: int) -> int:
        c = self.c
        link = arm.links[link_name]
        pos, orn = c.getLinkState(arm.body, link, computeForwardKinematics=True)[4:6]
        c.resetBasePositionAndOrientation(body, pos, orn)
        cid = c.createConstraint(arm.body, link, body, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0])
        c.changeConstraint(cid, maxForce=1e5)
        for j in range(-1, c.getNumJoints(arm.body)):
            for k in range(-1, c.getNumJoints(body)):
                c.setCollisionFilterPair(arm.body, body, j, k, 0)
        return cid

    def _attach_chisel(self, arm_name: str) -> None:
        arm = self.arms[arm_name]
        self.chisel = build_chisel(self.c)
        self.ft_constraint = self._attach(arm, "ft_sensor", self.chisel.body)
        self.ft_link = arm.links["ft_sensor"]
        arm.payload_mass = self.chisel.mass
        arm.payload_frame = "ft_sensor"
        arm.payload_id = -1

    def _attach_gripper(self, arm_name: str, max_width: float) -> None:
        arm = self.arms[arm_name]
        self.gripper = build_gripper(self.c, max_width)
        self.gripper_constraint = self._attach(arm, "iiwa_flange", self.gripper.body)
        arm.payload_mass = self.gripper.mass
        arm.payload_frame = "iiwa_flange"
        arm.payload_id = -1
        self._command_fingers(max_width, 40.0)

    # -- episodes ---------------------------------------------------------------------------------
    def reset_episode(self, seed: int) -> None:
        """New episode: robots home, a new draw of the workpiece (jitter and hidden bond strengths)."""
        c = self.c
        self.episode_seed = int(seed)
        self.rng = np.random.default_rng([int(self.sim.seed) & 0xFFFFFFFF, int(seed) & 0xFFFFFFFF])
        self._build_scene()
        for arm in self.arms.values():
            for j, qj in zip(arm.joints, arm.q_home, strict=True):
                c.resetJointState(arm.body, j, float(qj), 0.0)
            arm.q_cmd = arm.q_home.copy()
            arm.qd_cmd = np.zeros(arm.model.dof)
            arm.stopping = False
            arm.q, arm.qd = arm.q_home.copy(), np.zeros(arm.model.dof)
        self._update_gravity(list(self.arms.values()))
        for name, body in ((self.chisel_arm, self.chisel), (self.gripper_arm, self.gripper)):
            if body is not None and name is not None:
                arm = self.arms[name]
                link = arm.links["ft_sensor" if body is self.chisel else "iiwa_flange"]
                pos, orn = c.getLinkState(arm.body, link, computeForwardKinematics=True)[4:6]
                c.resetBasePositionAndOrientation(body.body, pos, orn)
                c.resetBaseVelocity(body.body, [0, 0, 0], [0, 0, 0])
        if self.gripper is not None:
            for j in self.gripper.fingers:
                c.resetJointState(self.gripper.body, j, self.gripper_max_width / 2, 0.0)
            self._command_fingers(self.gripper_max_width, 40.0)
            self.gripper_target = self.gripper_max_width
            self.regrasp_blocked = False
        self._settle_tools()
        self.draw = self.workpiece.sample(self.rng)
        self._build_sheet(self.draw)
        self.signals = TaskSignals()
        self.ft_history.clear()
        self._settle = self.settle_steps
        self.sample_epoch += 1

    def _settle_tools(self, duration: float = 0.2) -> None:
        """Step the arms holding still before the episode's clock runs: a freshly made tool constraint
        kicks for its first steps (a kN spike on the F/T), which must never reach the safety monitor."""
        n = max(1, round(duration / self.h))
        arms = list(self.arms.values())
        law, offsets, limits, tau = self._prepare_arms(arms, n)
        arm_step = self._arm_stepper(self._arm_blocks(arms), law, limits, tau)
        for k in range(n):
            if arms:
                arm_step(offsets[k])
            self.c.stepSimulation()
        for arm in arms:
            self._read_arm(arm)
        self._update_gravity(arms)
        self._read_ft()

    def _build_sheet(self, draw: EpisodeDraw) -> None:
        c = self.c
        wp = self.workpiece
        self.layout = wp.layout(draw.scale)
        sx, sy, _ = self.sim.substrate_center
        z_mid = self.surface_z + wp.sheet.standoff + wp.sheet.collision_thickness / 2
        self.sheet_origin = np.array([sx + draw.offset[0], sy + draw.offset[1], z_mid])
        self.sheet_yaw = draw.yaw
        self.sheet = build_sheet(c, self.layout, wp.sheet, self.sheet_origin, draw.yaw, dt=self.h)
        body = self.sheet.body
        # bonded flaps and the plate hang on the magnets 1.5 mm above the substrate and never touch it (their
        # resting, speculative contacts were a third of a physics step): a flap collides with it once free,
        # the plate once its first magnet has let go
        for j in range(-1, c.getNumJoints(body)):
            c.setCollisionFilterPair(body, self.substrate, j, -1, 0)
        self._plate_contact = False
        for arm in self.arms.values():  # the arms' links never reach the sheet: skip their pairs
            for j in range(c.getNumJoints(arm.body)):
                for k in range(-1, c.getNumJoints(body)):
                    c.setCollisionFilterPair(arm.body, body, j, k, 0)
        n = len(self.layout.flaps)
        self.flap_joints = list(range(n))
        rot = _rot_z(draw.yaw)
        flaps = self.layout.flaps

        def lift(xy: np.ndarray) -> np.ndarray:  # sheet-frame 2-vectors -> (n, 3), z = 0 (the mid-plane)
            return np.c_[xy, np.zeros(len(xy))]

        magnets = lift(np.array([f.magnet for f in flaps]))
        anchors = np.c_[self.sheet_origin[:2] + magnets[:, :2] @ rot.T, np.full(n, z_mid)]
        self.bonds = BondSet(draw.strengths, anchors, lift(np.array([f.hinge for f in flaps])),
                             lift(np.array([f.axis for f in flaps])), magnets)
        self.hinge_k = wp.sheet.hinge_stiffness
        self.hinge_kc = wp.sheet.hinge_coupling
        self.hinge_c = wp.sheet.hinge_damping
        self.flap_q0 = np.zeros(n)  # rest angles: 0 while bonded, rising to the release curl once free
        self.flap_q0_target = np.zeros(n)
        self._curling = False
        ring = np.eye(n)
        self.hinge_matrix = self.hinge_k * ring + self.hinge_kc * (2 * ring - np.roll(ring, 1, axis=1)
                                                                   - np.roll(ring, -1, axis=1))
        self._held: tuple[np.ndarray, np.ndarray] | None = None  # (map output, load) of the newest substep
        self._sheet_step: Callable[[int, int, tuple | None], None] | None = None  # made by _linearize_sheet
        self._raise_plate_inertia(body, magnets)

    def _raise_plate_inertia(self, body: int, magnets: np.ndarray) -> None:
        """An explicit spring is stable only while (omega h)^2 < 4: the plate's mass and inertia are raised to
        what its stiffest rigid mode on the bonds needs (omega h = ``BOND_OMEGA_H``), as the flaps' inertias
        are for their hinge springs. Gravity on the added mass is cancelled, so the sheet weighs what it is."""
        c = self.c
        info = c.getDynamicsInfo(body, -1)
        mass, inertia = float(info[0]), [float(v) for v in info[2]]
        scale = BOND_STIFFNESS * (self.h / BOND_OMEGA_H) ** 2
        x2, y2 = float(np.sum(magnets[:, 0] ** 2)), float(np.sum(magnets[:, 1] ** 2))
        need = [scale * y2, scale * x2, scale * (x2 + y2)]  # about the plate's x, y, z axes (COM at origin)
        new_mass = max(mass, scale * len(magnets))
        new_inertia = [max(a, b) for a, b in zip(inertia, need, strict=True)]
        c.changeDynamics(body, -1, mass=new_mass, localInertiaDiagonal=new_inertia)
        self.plate_lift = (new_mass - mass) * GRAVITY  # N, applied upward at the plate's centre every step

    # -- commands from devices --------------------------------------------------------------------
    def command_velocity(self, arm: str, qd: np.ndarray) -> None:
        a = self.arms[arm]
        a.qd_cmd = np.asarray(qd, dtype=np.float64).copy()
        a.stopping = False

    def stop_arm(self, arm: str) -> None:
        self.arms[arm].stopping = True

    def command_gripper(self, width: float, max_force: float) -> None:
        self.gripper_target = float(width)
        self.gripper_force_cmd = float(min(max_force, self.gripper_max_force))
        self._command_fingers(width, self.gripper_force_cmd)
        if self.grasp is not None and width > self.gripper_width() + 0.002:
            self._release_grasp(slip=False)
        if width > self.gripper_width() + 0.002:
            self.regrasp_blocked = False

    def _command_fingers(self, width: float, force: float) -> None:
        if self.gripper is None:
            return
        for j in self.gripper.fingers:
            self.c.setJointMotorControl2(self.gripper.body, j, p.POSITION_CONTROL, targetPosition=width / 2,
                                         force=max(force, 1.0) + 5.0, maxVelocity=0.12)

    def gripper_width(self) -> float:
        if self.gripper is None:
            return 0.0
        states = self.c.getJointStates(self.gripper.body, list(self.gripper.fingers))
        return float(states[0][0] + states[1][0])

    def gripper_motion(self) -> tuple[float, float]:
        """(width, opening rate) of the fingers from one read."""
        if self.gripper is None:
            return 0.0, 0.0
        states = self.c.getJointStates(self.gripper.body, self.gripper.fingers)
        return float(states[0][0] + states[1][0]), float(states[0][1] + states[1][1])

    def gripper_velocity(self) -> float:
        states = self.c.getJointStates(self.gripper.body, list(self.gripper.fingers))
        return float(states[0][1] + states[1][1])

    # -- stepping ---------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self._t0 + self.step_count * self.h

    def advance(self, dt: float) -> None:
        """Step physics by ``dt`` (a whole number of substeps) and advance the cell clock with it.

        What changes only at the control rate (the arms' commands and impedance matrices, the sheet's
        linearization) is folded into matrices and per-substep offsets before the loop, which then reads each
        body's state once per substep and does one product per group of bodies."""
        n = max(1, round(dt / self.h))
        c = self.c
        arms = list(self.arms.values())
        law, offsets, limits, tau = self._prepare_arms(arms, n)
        bodies = self._arm_blocks(arms)
        ft_cid = self.ft_constraint
        weight = self.chisel.mass * GRAVITY if self.chisel is not None else 0.0
        history = self.ft_history
        step_sim, constraint_state = c.stepSimulation, c.getConstraintState
        arm_step = self._arm_stepper(bodies, law, limits, tau)
        tick_peak2, peak = 0.0, (0.0, 0.0, 0.0)
        ft = None
        sheet = self.sheet is not None
        state = None
        if sheet:
            state = self._sheet_state()
            self._linearize_sheet(0, n, state)
        for k in range(n):
            if arms:
                arm_step(offsets[k])
            if sheet:
                self._sheet_step(k, n, state)  # substep 0 reuses the state the map was made at
                state = None
            step_sim()
            self.step_count += 1
            if ft_cid is not None:
                ft = constraint_state(ft_cid)
                history.append((self.step_count, ft))
                fz = ft[2] + weight  # the contact force: the flange load less the tool's weight
                f2 = ft[0] * ft[0] + ft[1] * ft[1] + fz * fz
                if f2 > tick_peak2:
                    tick_peak2, peak = f2, (ft[0], ft[1], fz)
            if self.grasp is not None:
                self._check_grasp_load()
        if sheet:
            self._store_bond_loads()
            self.flap_q0 = self._lin_q0_end
            self._curling = bool(np.count_nonzero(self.flap_q0 < self.flap_q0_target))
        if ft is not None:
            self.ft_world = np.array(ft[0:6])
            self.ft_world_force = self.ft_world[:3]
        self.clock.set(self.time)
        for arm, (_, _, i0, i1) in zip(arms, bodies, strict=True):
            arm.q_cmd, arm.qd_cmd = arm.q_cmd_next, arm.qd_cmd_next
            arm.tau = tau[i0:i1].copy()
            self._read_arm(arm)
        self._update_gravity(arms)
        self._update_grasp()
        self._update_fatigue()
        self.signals.update(self, math.sqrt(tick_peak2), np.array(peak))
        for hook in self.sample_hooks:
            try:
                hook()
            except Exception as exc:  # the device's next read makes the sample again and reports the error
                log.debug("sample hook %r failed: %s", hook, exc)

    def _arm_stepper(self, bodies: list[tuple[int, list[int], int, int]], law: np.ndarray,
                     limits: tuple[np.ndarray, np.ndarray], tau: np.ndarray) -> Callable[[np.ndarray], None]:
        """``step(offset)``: read every arm, apply its impedance torque ``law @ [q; qd] + offset`` (clipped to
        ``limits``, low and high, written into ``tau``) for one physics step. A closure with its names bound:
        it runs every substep, the hot path of the physics loop."""
        get_joints, control, torque = self.c.getJointStates, self.c.setJointMotorControlArray, p.TORQUE_CONTROL
        matmul, add, maximum, minimum, array = np.matmul, np.add, np.maximum, np.minimum, np.array
        tau_lo, tau_hi = limits

        def step(offset: np.ndarray) -> None:
            x: tuple[float, ...] = ()
            for body, joints, _, _ in bodies:
                q, qd, _, _ = zip(*get_joints(body, joints), strict=True)
                x += q + qd
            matmul(law, array(x), out=tau)
            add(tau, offset, out=tau)
            minimum(maximum(tau, tau_lo, out=tau), tau_hi, out=tau)
            forces = tau.tolist()
            for body, joints, i0, i1 in bodies:
                control(body, joints, torque, forces=forces[i0:i1])

        return step

    @staticmethod
    def _arm_blocks(arms: list[ArmSim]) -> list[tuple[int, list[int], int, int]]:
        """(body, joints, first, end) of every arm in the stacked torque vector."""
        out, i0 = [], 0
        for arm in arms:
            out.append((arm.body, arm.joints, i0, i0 + len(arm.joints)))
            i0 += len(arm.joints)
        return out

    def _prepare_arms(self, arms: list[ArmSim], n: int) -> tuple[Any, ...]:
        """Every arm's law for the next ``n`` substeps as one block-diagonal map: tau = law @ x + offsets[k] with
        x = [q_1; qd_1; q_2; qd_2 ...], the torque limits (low, high) and the torque vector the loop writes. The
        arrays are kept from tick to tick (per substep count and arm set): only the damping blocks and offsets
        change."""
        key = (n, tuple(id(arm) for arm in arms))
        entry = self._arm_buffers.get(key)
        if entry is None:
            dof = sum(len(arm.joints) for arm in arms)
            limits = (np.concatenate([arm.tau_min for arm in arms]) if arms else np.zeros(0),
                      np.concatenate([arm.tau_max for arm in arms]) if arms else np.zeros(0))
            law, offsets = np.zeros((dof, 2 * dof)), np.zeros((n, dof))
            views, i0 = [], 0
            for arm in arms:
                d = len(arm.joints)
                block = law[i0:i0 + d, 2 * i0:2 * (i0 + d)]
                block[:, :d] = -np.diag(arm.stiffness)  # the stiffness is the cell's, fixed when the arm is loaded
                views.append((arm, block[:, d:], offsets[:, i0:i0 + d]))
                i0 += d
            entry = ((law, offsets, limits, np.zeros(dof)), views)
            self._arm_buffers[key] = entry
        for arm, damping_block, arm_offsets in entry[1]:
            np.negative(arm.implicit_damping, out=damping_block)
            self._prepare_tick(arm, n, arm_offsets)
        return entry[0]

    def _prepare_tick(self, arm: ArmSim, n: int, offsets: np.ndarray) -> None:
        """The joint impedance law for the next ``n`` substeps: tau = K (q_cmd - q) + D (qd_cmd - qd') + g, its
        damping evaluated implicitly with the velocity qd' it leads to at the end of the step,
        (M + h D) qd' = M qd + h D qd_cmd, so tau = K (q_cmd - q) + D (M + h D)^-1 M (qd_cmd - qd) + g.

        The damping has to be implicit: explicit, it went unstable (a growing 2-step oscillation of the wrist,
        130 N on the F/T) when joints 3 and 5 lined up, as their counter-rotation has little inertia. The spring
        stays explicit (stable while sqrt(K / I) h < 2, met by every mode of the arm at >= 600 Hz): made
        implicit too, (M + h D + h^2 K) qd' = ..., it holds a steady load with only M (M + h S)^-1 K of its
        stiffness, S = h K + D; for the light wrist that was a fifth, and the held sheet bent joint 7 by
        0.15 rad during the peel (tracking-error aborts). The command q_cmd follows the integrated velocity
        (which holds within a tick, or brakes at ``stop_decel`` while stopping), so the torque is affine in
        [q; qd] with an offset per substep known before the loop; the offsets are written into ``offsets``
        (n rows, this arm's columns)."""
        h = self.h
        kk = arm.stiffness
        damp = arm.implicit_damping
        qd0 = arm.qd_cmd
        steps = self._steps(n)
        if arm.stopping:
            qd = np.sign(qd0) * np.maximum(np.abs(qd0) - arm.stop_decel * h * steps, 0.0)
            travel = np.vstack([np.zeros(len(qd0)), np.cumsum(qd[1:], axis=0) * h])
        else:
            qd0 = np.ascontiguousarray(qd0, dtype=np.float64)
            # qd0 on every row (np.broadcast_to's view, made without its 2 us of argument handling)
            qd = np.ndarray((n + 1, len(qd0)), np.float64, qd0, 0, (0, qd0.itemsize))
            travel = steps * (h * qd0)
        # the command moves monotonically per joint within a tick: clipping the sum = clipping every step
        lim = arm.model.limits
        q = np.minimum(np.maximum(arm.q_cmd + travel, lim.q_min), lim.q_max)
        np.add(q[:n] * kk, qd[:n] @ damp.T, out=offsets)
        offsets += arm.gravity_tau
        arm.q_cmd_next = q[n].copy()
        arm.qd_cmd_next = qd[n].copy() if arm.stopping else qd0  # not stopping: the command holds

    def _steps(self, n: int) -> np.ndarray:
        """The column [0, 1, .. n] (float), made once per substep count."""
        steps = self._steps_cache.get(n)
        if steps is None:
            steps = np.arange(n + 1, dtype=np.float64)[:, None]
            self._steps_cache[n] = steps
        return steps

    def _read_arm(self, arm: ArmSim) -> None:
        """The arm's joint state after the newest physics step (what its device reports)."""
        q, qd, _, _ = zip(*self.c.getJointStates(arm.body, arm.joints), strict=True)
        arm.q = np.array(q)
        arm.qd = np.array(qd)

    def _update_gravity(self, arms: list[ArmSim]) -> None:
        """Gravity compensation and the implicit impedance matrices of ``arms``, once per control period (one
        stacked solve for all of them: np.linalg.solve's argument and error-state handling cost more than the
        7 x 7 solve itself)."""
        if not arms:
            return
        pin = _pinocchio()
        lhs, rhs = self._solve_buffers(len(arms), len(arms[0].joints))
        for i, arm in enumerate(arms):
            model = arm.model
            if arm.gravity_set:  # RobotModel.gravity less re-setting the (constant) gravity vector of the model
                g = np.array(pin.computeGeneralizedGravity(model.model, model.data, arm.q))
            else:
                g = model.gravity(arm.q)
                arm.gravity_set = True
            mass = pin.crba(model.model, model.data, arm.q)
            mass = np.where(arm.upper, mass, mass.T)  # crba fills the upper triangle
            if arm.payload_mass > 0:
                if arm.payload_id < 0 or arm.payload_up is None or arm.payload_up[0] != arm.payload_mass:
                    arm.payload_id = model.frame_id(arm.payload_frame)
                    # the payload's weight in the arm's base axes (constant while the payload is)
                    arm.payload_up = (arm.payload_mass,
                                      model.base[:3, :3].T @ np.array([0.0, 0.0, arm.payload_mass * GRAVITY]))
                jac = pin.computeFrameJacobian(model.model, model.data, arm.q, arm.payload_id,
                                               pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]  # in the base axes
                g = g + jac.T @ arm.payload_up[1]
                mass = mass + arm.payload_mass * (jac.T @ jac)
            arm.gravity_tau = g
            if arm.step_damping is None or arm.step_damping[0] != self.h:
                arm.step_damping = (self.h, np.diag(self.h * arm.damping), arm.damping[:, None])
            np.add(mass, arm.step_damping[1], out=lhs[i])  # M + h D
            rhs[i] = mass
        solved = np.linalg.solve(lhs, rhs)  # (M + h D)^-1 M, per arm
        for i, arm in enumerate(arms):
            arm.implicit_damping = arm.step_damping[2] * solved[i]

    def _solve_buffers(self, count: int, dof: int) -> tuple[np.ndarray, np.ndarray]:
        key = (count, dof)
        bufs = self._solve_cache.get(key)
        if bufs is None:
            bufs = self._solve_cache[key] = (np.zeros((count, dof, dof)), np.zeros((count, dof, dof)))
        return bufs

    def _sheet_state(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple, tuple, tuple, tuple]:
        """(hinge angles, hinge rates, plate position, orientation, linear and angular velocity), read once."""
        c = self.c
        body = self.sheet.body
        q, qd, _, _ = zip(*c.getJointStates(body, self.flap_joints), strict=False)
        pos, orn = c.getBasePositionAndOrientation(body)
        lin, ang = c.getBaseVelocity(body)
        return q, qd, pos, orn, lin, ang

    def _bond_constants(self) -> _BondConstants:
        """What the linearization needs of the held bonds that does not depend on the sheet's state: made again
        only when the held set changes (a release, a new sheet)."""
        b = self.bonds
        k = self._bond_consts
        if k is not None and k.index is b.index and k.bonds is b:
            return k
        k = _BondConstants(b, self.hinge_matrix, self.hinge_c)
        self._bond_consts = k
        return k

    def _linearize_sheet(self, k0: int, n: int, state: tuple | None = None) -> None:
        """Hinge springs and magnet bonds as one map, linear in the sheet's state about where it is now, for
        substeps ``k0`` .. ``n - 1`` of this tick; ``state``: the sheet's state now, if already read.

        Hinges: tau = -k (q - q0) - c qd - kc (2 q - q_left - q_right). Bonds: each held magnet pulls its flap's
        magnet point x back to its anchor a, F = -K_b (x - a) - D_b v, an applied force (the rigid point
        constraints they replace took over half of every physics step at the solver iterations that release
        locality needed). With J the Jacobian of the magnet points in the sheet's coordinates (plate position,
        plate rotation, hinge angles), the generalized force is J^T F and F = F0 - K_b J dxi - D_b J dxi/dt.
        Within a tick the sheet moves far less than the linearization needs (checked every substep, redone
        once a held flap has turned 0.02 rad or the plate 0.01 rad); it is redone every tick and on every
        release, so that the map is exact where it is made."""
        q, _, pos, orn, _, _ = self._sheet_state() if state is None else state
        q = np.array(q)
        nf = len(q)
        bk = self._bond_constants()
        idx = bk.idx
        m = bk.m
        dof = bk.dof
        rot = np.array(self.c.getMatrixFromQuaternion(orn)).reshape(3, 3)
        qi = q[idx, None]
        cq, sq = np.cos(qi), np.sin(qi)
        r = (bk.hinge_c3 + bk.c1 * cq + bk.c2 * sq) @ rot.T
        t = (bk.c2 * cq - bk.c1 * sq) @ rot.T
        jac = bk.jac_template.copy()
        jac[:, _SKEW_ROWS, _SKEW_COLS] = r[:, _SKEW_FROM] * _SKEW_SIGN  # -[r]x: a small plate rotation th
        jac[bk.rows, :, bk.cols] = t  # moves x by th x r
        jac = jac.reshape(3 * m, dof)
        jtj = jac.T @ jac
        # every entry of the gain is written here: [-K_b J^T J, -D_b J^T J] less the hinges' springs and dampers
        # in the top rows, then the bond forces by axis, [Fx of every held bond, Fy ..., Fz ...] = [-K_b J, -D_b J]
        np.multiply(jtj[:, None, :], _BOND_GAINS, out=bk.gain_top)
        bk.gain_hinges -= bk.hinge_block
        np.multiply(jac.reshape(m, 3, dof).transpose(1, 0, 2)[:, :, None, :], _BOND_GAINS, out=bk.gain_bonds)
        f0 = -BOND_STIFFNESS * (np.asarray(pos) + r - bk.anchor)
        y0 = np.empty(dof + 3 * m)  # [J^T F0; F0 by axis]
        np.matmul(jac.T, f0.reshape(-1), out=y0[:dof])
        y0[dof:].reshape(3, m)[:] = f0.T
        # the hinges' rest angles over the remaining substeps (a freed flap's rest angle rises to its curl)
        if self._curling:
            steps = self._steps(n)[k0 + 1:]  # counted from the tick's start
            q0 = np.minimum(self.flap_q0 + CURL_RATE * self.h * steps, self.flap_q0_target)
            self._lin_q0_end = q0[-1].copy()
            rest = q0 - q
        else:
            self._lin_q0_end = self.flap_q0  # never changed in place: a new array whenever it changes
            rest = np.empty((n - k0, nf))
            rest[:] = self.flap_q0 - q
        hinge = rest @ self.hinge_matrix.T  # row k - k0: substep k
        self._lin_idx = idx
        self._sheet_step = self._sheet_step_fn(orn_inv=(-orn[0], -orn[1], -orn[2], orn[3]), p0=pos, q_lin=q,
                                               held=bk.held, gain=bk.gain, y_lin=y0, hinge=hinge, k0=k0,
                                               strength=self.bonds.effective[idx])

    def _sheet_step_fn(self, *, orn_inv: tuple[float, ...], p0: tuple[float, ...], q_lin: np.ndarray,
                       held: np.ndarray, gain: np.ndarray, y_lin: np.ndarray, strength: np.ndarray,
                       hinge: np.ndarray, k0: int) -> Callable[[int, int, tuple | None], None]:
        """The substep function of one linearization (the map's constants bound in a closure, the physics
        step's hot path): ``step(k, n, state)`` applies the sheet's hinge torques and bond forces for substep
        ``k`` of ``n``; ``state``: the sheet's state (see _sheet_state) if already read, else None."""
        c = self.c
        body, joints, lift = self.sheet.body, self.flap_joints, self.plate_lift
        get_joints, get_pose, get_velocity = c.getJointStates, c.getBasePositionAndOrientation, c.getBaseVelocity
        control, push, twist = c.setJointMotorControlArray, c.applyExternalForce, c.applyExternalTorque
        torque_mode, world_frame = p.TORQUE_CONTROL, p.WORLD_FRAME
        hypot, minimum, count_nonzero, array = np.hypot, np.minimum, np.count_nonzero, np.array
        x0, y0, z0, w0 = orn_inv
        px, py, pz = p0
        dof = len(q_lin) + 6
        m = len(strength)
        fx, fy, fz = slice(dof, dof + m), slice(dof + m, dof + 2 * m), slice(dof + 2 * m, None)
        shear = self.workpiece.bonds.shear_factor

        def step(k: int, n: int, state: tuple | None) -> None:
            if state is None:
                q, qd, _, _ = zip(*get_joints(body, joints), strict=False)
                pos, orn = get_pose(body)
                lin, ang = get_velocity(body)
            else:
                q, qd, pos, orn, lin, ang = state
            x, y, z, w = orn  # the plate's small rotation since the linearization: 2 vec(orn * orn0^-1)
            sign = 2.0 if w * w0 - x * x0 - y * y0 - z * z0 >= 0 else -2.0
            th0 = sign * (w * x0 + x * w0 + y * z0 - z * y0)
            th1 = sign * (w * y0 - x * z0 + y * w0 + z * x0)
            th2 = sign * (w * z0 + x * y0 - y * x0 + z * w0)
            xi = array((pos[0] - px, pos[1] - py, pos[2] - pz, th0, th1, th2, *q, *lin, *ang, *qd))
            dq = xi[6:dof]
            dq -= q_lin
            if m and (th0 * th0 + th1 * th1 + th2 * th2 > 1e-4 or (dq * dq) @ held > 4e-4):
                state = (q, qd, pos, orn, lin, ang)
                self._linearize_sheet(k, n, state)
                return self._sheet_step(k, n, state)
            out = gain @ xi
            out += y_lin
            if m:
                # load = max(tension, 0) + shear |F_xy|, tension = -F_z: the same bits as shear |F_xy| - min(F_z, 0)
                load = shear * hypot(out[fx], out[fy])
                load -= minimum(out[fz], 0.0)
                self._held = (out, load)
                if self._settle > 0:
                    self._settle -= 1
                else:
                    over = load > strength
                    if count_nonzero(over):
                        state = (q, qd, pos, orn, lin, ang)
                        self._store_bond_loads()
                        self._release_bonds(self._lin_idx[over])
                        self._linearize_sheet(k, n, state)
                        return self._sheet_step(k, n, state)
            else:
                self._held = None
            torques = out[6:dof]
            torques += hinge[k - k0]
            f = out[:dof].tolist()
            control(body, joints, torque_mode, forces=f[6:])
            push(body, -1, (f[0], f[1], f[2] + lift), pos, world_frame)
            twist(body, -1, (f[3], f[4], f[5]), world_frame)
            return None

        return step

    def _store_bond_loads(self) -> None:
        """The held bonds' tension and load of the newest substep into the bond set."""
        if self._held is None:
            return
        out, load = self._held
        b = self.bonds
        m = len(load)
        b.tension[self._lin_idx] = -out[len(out) - m:]
        b.load[self._lin_idx] = load

    def _release_bonds(self, which: np.ndarray) -> None:
        c = self.c
        for i in which.tolist():
            load = float(self.bonds.load[i])
            self.bonds.release(i, self.time)
            self.flap_q0_target[i] = self.workpiece.sheet.release_curl
            # a free flap can be pushed onto the substrate: from now on it collides with it (and so does the
            # plate, which the magnets no longer all hold)
            c.setCollisionFilterPair(self.sheet.body, self.substrate, i, -1, 1)
            self._curling = True
            self.signals.event(self.time, "bond_release", bond=i, load=round(load, 3))
        if not self._plate_contact:
            c.setCollisionFilterPair(self.sheet.body, self.substrate, -1, -1, 1)
            self._plate_contact = True

    def _read_ft(self) -> None:
        if self.ft_constraint is None:
            return
        # getConstraintState of the flange-tool JOINT_FIXED: the load the tool puts on the flange, world axes
        # (measured: at rest it reads the tool's weight, -m g along world z); rotated into the sensor frame
        # with the rotation of this tick (it changes little within one control period)
        state = self.c.getConstraintState(self.ft_constraint)
        self.ft_world = np.array(state[0:6])
        self.ft_world_force = self.ft_world[:3]

    def ft_sensor_frame(self) -> np.ndarray:
        """The newest noise-free wrench in the sensor frame [f; tau]."""
        rot = self.ft_rotation()
        return np.concatenate([rot.T @ self.ft_world[:3], rot.T @ self.ft_world[3:]])

    def ft_rotation(self) -> np.ndarray:
        orn = self.c.getLinkState(self.arms[self.chisel_arm].body, self.ft_link)[5]
        return np.array(self.c.getMatrixFromQuaternion(orn)).reshape(3, 3)

    def contact_force_world(self) -> np.ndarray:
        """External (contact) force on the chisel, world frame: the sensor's reading less the tool's weight."""
        if self.ft_constraint is None:
            return np.zeros(3)
        weight = self._tool_weight
        if weight is None or weight[2] != -self.chisel.mass * GRAVITY:
            weight = self._tool_weight = np.array([0.0, 0.0, -self.chisel.mass * GRAVITY])
        return self.ft_world_force - weight

    def bond_tensions(self) -> np.ndarray:
        """Tension (N, positive pulling the sheet off its magnet) of every bond; NaN where released."""
        return np.where(self.bonds.held, self.bonds.tension, np.nan)

    def _update_fatigue(self) -> None:
        """A fluctuating load above ``fatigue_threshold`` of a bond's strength wears it, once per tick."""
        bc = self.workpiece.bonds
        b = self.bonds
        if bc.fatigue_rate > 0:
            wear = b.held & (b.load > bc.fatigue_threshold * b.effective)
            if np.count_nonzero(wear):
                worn = b.effective - bc.fatigue_rate * np.abs(b.load - b.last_load)
                b.effective = np.where(wear, np.maximum(worn, bc.fatigue_floor * b.strength), b.effective)
        b.last_load = b.load.copy()

    # -- grasp (friction model) -------------------------------------------------------------------
    def _update_grasp(self) -> None:
        if self.gripper is None or self.sheet is None or self.grasp is not None or self.regrasp_blocked:
            return
        width = self.gripper_width()
        if self.gripper_target > width - 0.0005:
            return
        c = self.c
        links = []
        for f in self.gripper.fingers:
            pts = c.getContactPoints(self.gripper.body, self.sheet.body, f)
            links.append({pt[4] for pt in pts if pt[9] > 0.5})
        common = links[0] & links[1]
        if not common:
            return
        link = sorted(common)[0]
        g_pos, g_orn = c.getBasePositionAndOrientation(self.gripper.body)
        s_pos, s_orn = (c.getBasePositionAndOrientation(self.sheet.body) if link < 0
                        else c.getLinkState(self.sheet.body, link)[0:2])
        inv_pos, inv_orn = c.invertTransform(g_pos, g_orn)
        rel_pos, rel_orn = c.multiplyTransforms(inv_pos, inv_orn, s_pos, s_orn)
        cid = c.createConstraint(self.gripper.body, -1, self.sheet.body, link, p.JOINT_FIXED, [0, 0, 0],
                                 rel_pos, [0, 0, 0], rel_orn, [0, 0, 0, 1])
        c.changeConstraint(cid, maxForce=1e4)
        self.grasp = cid
        self.grasp_link = link
        self._gripper_sheet_collisions(False)
        self.grasp_capacity = 2 * GRIP_FRICTION * self.gripper_force_cmd
        self._grasp_settle = self.settle_steps
        self.signals.event(self.time, "grasp", link=int(link))

    def _gripper_sheet_collisions(self, enabled: bool) -> None:
        """While the sheet is held, gripper and sheet move as one: their contacts would only fight the grasp
        constraint (measured: the held sheet pressing the fingers twisted the wrist into tracking aborts)."""
        c = self.c
        for j in range(-1, c.getNumJoints(self.gripper.body)):
            for k in range(-1, c.getNumJoints(self.sheet.body)):
                c.setCollisionFilterPair(self.gripper.body, self.sheet.body, j, k, int(enabled))

    def _check_grasp_load(self) -> None:
        if self.grasp is None:
            return
        if self._grasp_settle > 0:
            self._grasp_settle -= 1
            return
        f = self.c.getConstraintState(self.grasp)
        load = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
        self.signals.grip_load = load
        if load > self.grasp_capacity:
            self._release_grasp(slip=True, load=load)

    def _release_grasp(self, slip: bool, load: float = 0.0) -> None:
        if self.grasp is None:
            return
        self.c.removeConstraint(self.grasp)
        self.grasp = None
        self.grasp_link = -1
        self._gripper_sheet_collisions(True)
        if slip:
            self.regrasp_blocked = True
            self.signals.event(self.time, "gripper_slip", load=round(load, 2))

    # -- what the policies and the records see ----------------------------------------------------
    def sheet_pose(self) -> tuple[np.ndarray, float]:
        pos, orn = self.c.getBasePositionAndOrientation(self.sheet.body)
        yaw = self.c.getEulerFromQuaternion(orn)[2]
        return np.array(pos), float(yaw)

    def task_context(self) -> dict[str, Any]:
        """The workpiece as a human demonstrator sees it: geometry where the sheet lies now (it can shift once
        its magnets have let go), which edges have visibly lifted."""
        pos, yaw = self.sheet_pose()
        rot = _rot_z(yaw)
        origin = pos[:2]
        poly = (self.layout.polygon @ rot.T) + origin
        flaps = []
        for i, flap in enumerate(self.layout.flaps):
            edge = origin + rot @ flap.edge_point
            flaps.append({"edge_point": edge.tolist(), "normal": (rot @ flap.normal).tolist(),
                          "magnet": (origin + rot @ flap.magnet).tolist(), "s": flap.s,
                          "lifted": not bool(self.bonds.held[i])})
        return {
            "shape": self.workpiece.name, "polygon": poly.tolist(), "center": origin.tolist(),
            "yaw": yaw, "scale": self.draw.scale if self.draw else 1.0,
            "surface_z": self.surface_z, "sheet_bottom_z": self.surface_z + self.workpiece.sheet.standoff,
            "sheet_thickness": self.workpiece.sheet.collision_thickness, "flap_width": self.workpiece.sheet.flap_width,
            "bond_count": len(self.bonds), "flaps": flaps, "sheet_lift": float(pos[2] - self.sheet.rest_z),
            "grasped": self.grasp is not None, "time": self.time,
        }

    def task_hidden(self) -> dict[str, Any]:
        out = self.draw.hidden() if self.draw else {}
        out["workpiece"] = self.workpiece.name
        return out

    def register(self, resources: dict[str, Any]) -> None:
        resources["stepper"] = self
        resources["task_context"] = self.task_context
        resources["task_hidden"] = self.task_hidden
        resources["episode_reset"] = self.reset_episode
        resources["task_signals"] = lambda: self.signals

    def close(self) -> None:
        with contextlib.suppress(Exception):  # already gone
            self.c.disconnect()


def _quat(r: np.ndarray) -> list[float]:
    import pinocchio as pin

    q = pin.Quaternion(np.asarray(r, dtype=np.float64))
    return [q.x, q.y, q.z, q.w]


def get_world(context: Any, workpiece: Workpiece | None = None) -> PybulletWorld:
    """The cell's one world, built on first use and registered in ``context.resources``."""

    def build() -> PybulletWorld:
        if context.cell is None:
            raise ValueError("pybullet devices need the cell config in their DeviceContext")
        world = PybulletWorld(context.cell, context.clock, workpiece)
        world.register(context.resources)
        return world

    return context.shared("pybullet_world", build)
