"""The simulated cell: one PyBullet world shared by the sim devices of a cell.

Physics at ``simulation.physics_hz`` in fixed substeps. Each arm is torque-controlled by a joint impedance law
tracking its integrated joint-velocity command, with gravity (and tool-load) compensation, as the real iiwa's
joint impedance mode under FRI position commands. The sheet is a centre plate plus one hinged flap per magnet
with explicit spring torques; each magnet is one rigid point constraint, removed (released for good) once its
load exceeds its strength. The world registers itself in the device context as ``stepper`` (advance),
``task_context`` (what a human demonstrator sees), ``task_hidden`` (bond strengths, for records only),
``episode_reset`` and ``task_signals``.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
from collections import deque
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
# getConstraintState of a POINT2POINT on a flap: +z is tension (measured: the resting weight reads -m g)
P2P_TENSION_SIGN = 1.0
SETTLE_STEPS = 24  # substeps after a (re)build before bonds may release (constraint start-up transients)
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
        bound = functools.partial(fn, physicsClientId=self.client)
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
    gravity_tau: np.ndarray = field(default_factory=lambda: np.zeros(7))
    implicit_b: np.ndarray = field(default_factory=lambda: np.zeros((7, 7)))  # (M + hD + h^2 K)^-1 M
    implicit_a: np.ndarray = field(default_factory=lambda: np.zeros((7, 7)))  # h (M + hD + h^2 K)^-1
    stop_decel: float = 4.0  # rad/s^2 while stopping


@dataclass
class Bond:
    index: int
    flap: int
    point: np.ndarray  # world
    strength: float
    effective: float
    constraint: int | None
    released_at: float | None = None
    last_load: float = 0.0
    peak_load: float = 0.0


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
        self.ft_history: deque[tuple[int, np.ndarray]] = deque(maxlen=4 * substeps)  # (step, ft_world)
        self.episode_seed = sim.seed
        self.rng = np.random.default_rng(sim.seed)
        self.bonds: list[Bond] = []
        self.signals = TaskSignals()
        self.draw: EpisodeDraw | None = None
        self._settle = 0
        self.reset_episode(sim.seed)

    def _build_scene(self) -> None:
        """(Re)build every body from scratch, so that an episode depends on its seed only, not on the
        solver and contact caches left by the episodes before it."""
        c = self.c
        sim, cell = self.sim, self.cell
        c.resetSimulation()
        c.setGravity(0, 0, -GRAVITY)
        c.setPhysicsEngineParameter(fixedTimeStep=self.h, numSolverIterations=sim.solver_iterations,
                                    deterministicOverlappingPairs=1, numSubSteps=0)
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
        self.bonds = []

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

    def _attach_gripper(self, arm_name: str, max_width: float) -> None:
        arm = self.arms[arm_name]
        self.gripper = build_gripper(self.c, max_width)
        self.gripper_constraint = self._attach(arm, "iiwa_flange", self.gripper.body)
        arm.payload_mass = self.gripper.mass
        arm.payload_frame = "iiwa_flange"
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
            self._update_gravity(arm)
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
        self._settle = SETTLE_STEPS

    def _settle_tools(self, steps: int = 120) -> None:
        """Step the arms holding still before the episode's clock runs: a freshly made tool constraint
        kicks for its first steps (a kN spike on the F/T), which must never reach the safety monitor."""
        for _ in range(steps):
            for arm in self.arms.values():
                self._arm_torques(arm)
            self.c.stepSimulation()
        for arm in self.arms.values():
            self._update_gravity(arm)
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
        for j in range(-1, c.getNumJoints(body)):
            if j >= 0:
                c.setCollisionFilterPair(body, self.substrate, j, -1, 0)
        for arm in self.arms.values():  # the arms' links never reach the sheet: skip their pairs
            for j in range(c.getNumJoints(arm.body)):
                for k in range(-1, c.getNumJoints(body)):
                    c.setCollisionFilterPair(arm.body, body, j, k, 0)
        n = len(self.layout.flaps)
        self.flap_joints = list(range(n))
        rot = _rot_z(draw.yaw)
        self.bonds = []
        for i, flap in enumerate(self.layout.flaps):
            world_xy = self.sheet_origin[:2] + rot @ flap.magnet
            point = np.array([world_xy[0], world_xy[1], z_mid])
            com_pos, com_orn = c.getLinkState(body, i, computeForwardKinematics=True)[0:2]
            inv_pos, inv_orn = c.invertTransform(com_pos, com_orn)
            local, _ = c.multiplyTransforms(inv_pos, inv_orn, point.tolist(), [0, 0, 0, 1])
            cid = c.createConstraint(body, i, -1, -1, p.JOINT_POINT2POINT, [0, 0, 0], local, point.tolist())
            c.changeConstraint(cid, maxForce=1e4)
            s = float(draw.strengths[i])
            self.bonds.append(Bond(i, i, point, s, s, cid))
        self.hinge_k = wp.sheet.hinge_stiffness
        self.hinge_kc = wp.sheet.hinge_coupling
        self.hinge_c = wp.sheet.hinge_damping
        self.flap_q = np.zeros(n)
        self.flap_q0 = np.zeros(n)  # rest angles: 0 while bonded, rising to the release curl once free
        self.flap_q0_target = np.zeros(n)
        self._curling = False
        self._prev = np.roll(np.arange(n), 1)
        self._next = np.roll(np.arange(n), -1)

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

    def gripper_velocity(self) -> float:
        states = self.c.getJointStates(self.gripper.body, list(self.gripper.fingers))
        return float(states[0][1] + states[1][1])

    # -- stepping ---------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self._t0 + self.step_count * self.h

    def advance(self, dt: float) -> None:
        """Step physics by ``dt`` (a whole number of substeps) and advance the cell clock with it."""
        n = max(1, round(dt / self.h))
        c = self.c
        tick_peak = 0.0
        peak_vec = np.zeros(3)
        for _ in range(n):
            for arm in self.arms.values():
                self._arm_torques(arm)
            self._sheet_torques()
            c.stepSimulation()
            self.step_count += 1
            for arm in self.arms.values():
                self._integrate(arm)
            self._read_ft()
            if self.ft_constraint is not None:
                self.ft_history.append((self.step_count, self.ft_world))
            self._check_bonds()
            self._check_grasp_load()
            f = self.contact_force_world()
            norm = float(np.linalg.norm(f))
            if norm > tick_peak:
                tick_peak, peak_vec = norm, f
            self.clock.set(self.time)
        for arm in self.arms.values():
            self._update_gravity(arm)
        self._update_grasp()
        self._update_fatigue()
        self.signals.update(self, tick_peak, peak_vec)

    def _arm_torques(self, arm: ArmSim) -> None:
        """The joint impedance law, evaluated implicitly: with the joint velocity the law itself leads to at the
        end of the step (M + h D + h^2 K) qd' = M qd + h (K e + D qd_cmd), so that it is stable at any gain and
        step. An explicit law went unstable (a growing 2-step oscillation of the wrist, 130 N on the F/T) when
        joints 3 and 5 lined up: their counter-rotation has little inertia for D h / I < 2."""
        states = self.c.getJointStates(arm.body, arm.joints)
        arm.q = np.fromiter((s[0] for s in states), np.float64, len(states))
        arm.qd = np.fromiter((s[1] for s in states), np.float64, len(states))
        e = arm.q_cmd - arm.q
        qd_next = arm.implicit_b @ arm.qd + arm.implicit_a @ (arm.stiffness * e + arm.damping * arm.qd_cmd)
        tau = arm.stiffness * (e - self.h * qd_next) + arm.damping * (arm.qd_cmd - qd_next) + arm.gravity_tau
        arm.tau = np.clip(tau, -arm.tau_max, arm.tau_max)
        self.c.setJointMotorControlArray(arm.body, arm.joints, p.TORQUE_CONTROL, forces=arm.tau.tolist())

    def _integrate(self, arm: ArmSim) -> None:
        if arm.stopping:
            dv = arm.stop_decel * self.h
            arm.qd_cmd = np.sign(arm.qd_cmd) * np.maximum(np.abs(arm.qd_cmd) - dv, 0.0)
        q_next = arm.q_cmd + arm.qd_cmd * self.h
        lo, hi = arm.model.limits.q_min, arm.model.limits.q_max
        arm.q_cmd = np.clip(q_next, lo, hi)

    def _update_gravity(self, arm: ArmSim) -> None:
        """Gravity compensation and the implicit impedance matrices, once per control period."""
        import pinocchio as pin

        g = arm.model.gravity(arm.q)
        mass = pin.crba(arm.model.model, arm.model.data, arm.q).copy()
        mass = np.triu(mass) + np.triu(mass, 1).T
        if arm.payload_mass > 0:
            arm.model.update(arm.q)
            jac = arm.model.frame_jacobian(arm.payload_frame)
            g = g + jac[:3].T @ np.array([0.0, 0.0, arm.payload_mass * GRAVITY])
            mass += arm.payload_mass * jac[:3].T @ jac[:3]
        arm.gravity_tau = g
        h = self.h
        inv = np.linalg.inv(mass + np.diag(h * arm.damping + h * h * arm.stiffness))
        arm.implicit_b = inv @ mass
        arm.implicit_a = h * inv

    def _sheet_torques(self) -> None:
        if self.sheet is None:
            return
        states = self.c.getJointStates(self.sheet.body, self.flap_joints)
        q = np.fromiter((s[0] for s in states), np.float64, len(states))
        qd = np.fromiter((s[1] for s in states), np.float64, len(states))
        self.flap_q = q
        if self._curling:
            step = CURL_RATE * self.h
            self.flap_q0 = np.minimum(self.flap_q0 + step, self.flap_q0_target)
            self._curling = bool(np.any(self.flap_q0 < self.flap_q0_target))
        d = q - self.flap_q0
        tau = -self.hinge_k * d - self.hinge_c * qd - self.hinge_kc * (2 * d - d[self._prev] - d[self._next])
        self.c.setJointMotorControlArray(self.sheet.body, self.flap_joints, p.TORQUE_CONTROL, forces=tau.tolist())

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
        return self.ft_world_force - np.array([0.0, 0.0, -self.chisel.mass * GRAVITY])

    def _check_bonds(self) -> None:
        if self._settle > 0:
            self._settle -= 1
            return
        c = self.c
        shear_factor = self.workpiece.bonds.shear_factor
        for b in self.bonds:
            if b.constraint is None:
                continue
            f = c.getConstraintState(b.constraint)
            tension = P2P_TENSION_SIGN * f[2]
            load = max(tension, 0.0) + shear_factor * math.hypot(f[0], f[1])
            b.peak_load = max(b.peak_load, load)
            b.current_load = load
            if load > b.effective:
                c.removeConstraint(b.constraint)
                b.constraint = None
                b.released_at = self.time
                self.flap_q0_target[b.flap] = self.workpiece.sheet.release_curl
                # a free flap can be pushed onto the substrate: from now on it collides with it
                c.setCollisionFilterPair(self.sheet.body, self.substrate, b.flap, -1, 1)
                self._curling = True
                self.signals.event(self.time, "bond_release", bond=b.index, load=round(load, 3))

    def bond_tensions(self) -> np.ndarray:
        """Tension (N, positive pulling the sheet off its magnet) of every bond; NaN where released."""
        out = np.full(len(self.bonds), np.nan)
        for b in self.bonds:
            if b.constraint is not None:
                out[b.index] = P2P_TENSION_SIGN * self.c.getConstraintState(b.constraint)[2]
        return out

    def _update_fatigue(self) -> None:
        bc = self.workpiece.bonds
        for b in self.bonds:
            if b.constraint is None:
                continue
            load = getattr(b, "current_load", 0.0)
            if load > bc.fatigue_threshold * b.effective:
                b.effective = max(b.effective - bc.fatigue_rate * abs(load - b.last_load),
                                  bc.fatigue_floor * b.strength)
            b.last_load = load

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
        self._grasp_settle = SETTLE_STEPS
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
                          "lifted": bool(self.bonds[i].constraint is None)})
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
