"""Bodies of the simulated cell: substrate, chisel, gripper, the hinged-flap sheet (pybullet, one client).

Every builder takes a pybullet client (``client.PhysicsClient``, bound to one physics client) and returns
body ids (and the per-body facts the world needs). Geometry follows the robot model's tool frames: the
chisel body's frame is the ``ft_sensor`` frame and its wedge edge lies at ``chisel_tip``; the gripper
body's frame is ``iiwa_flange`` and its finger tips straddle ``gripper_tcp``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from dpaftg_ctrl.config.simulation import SheetConfig
from dpaftg_ctrl.drivers.sim.geometry import SheetLayout

__all__ = ["GRAVITY", "ChiselBody", "GripperBody", "SheetBody", "build_chisel", "build_gripper", "build_sheet",
           "build_substrate", "quat_from_matrix"]

GRAVITY = 9.81  # m/s^2, along -z of the world

MESH_MARGIN = 0.001  # pybullet's collision margin around convex meshes on links (measured: 1 mm)
CHISEL_MASS = 0.2
CHISEL_SHAFT_MASS = 0.01
GRIPPER_MASS = 0.6
FINGER_MASS = 0.05
# chisel, in the ft_sensor frame: 40 mm collar along z, then the shaft at 45 degrees (as the URDF's tool frame)
CHISEL_TIP = np.array([0.12 * math.sin(math.pi / 4), 0.0, 0.04 + 0.12 * math.sin(math.pi / 4)])
CHISEL_BLADE_LENGTH = 0.03
CHISEL_BLADE_WIDTH = 0.02
CHISEL_BLADE_THICKNESS = 0.004  # 7.6 degree single bevel, flat face down (tip frame x points away from it)
CHISEL_EDGE = 0.0002
# gripper, in the flange frame
FINGER_LENGTH = 0.05
FINGER_TIP_Z = 0.18  # the TCP (0.17) sits 10 mm inside the finger tips
PALM_LENGTH = 0.12


def quat_from_matrix(r: np.ndarray) -> list[float]:
    """pybullet's (x, y, z, w) of a rotation matrix."""
    import pinocchio as pin

    q = pin.Quaternion(r)
    return [q.x, q.y, q.z, q.w]


def _tip_rotation() -> np.ndarray:
    """ft_sensor <- chisel_tip: 45 degrees about y (the URDF's chisel_tip_joint)."""
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def build_substrate(c: p, center: tuple[float, float, float], size: tuple[float, float]) -> int:
    """The rigid base plate (static), its top face at ``center``."""
    half = [size[0] / 2, size[1] / 2, 0.02]
    pos = [center[0], center[1], center[2] - 0.02]
    col = c.createCollisionShape(p.GEOM_BOX, halfExtents=half)
    vis = c.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.35, 0.35, 0.38, 1])
    body = c.createMultiBody(0.0, col, vis, basePosition=pos)
    c.changeDynamics(body, -1, lateralFriction=0.3, restitution=0.0, contactStiffness=1e5, contactDamping=2e3)
    return body


@dataclass
class ChiselBody:
    body: int
    mass: float
    tip_in_body: np.ndarray  # tip point in the body (= ft_sensor) frame


def build_chisel(c: p) -> ChiselBody:
    """The cranked chisel as its own body (so that its wedge gets collisionMargin 0); frame = ft_sensor."""
    r_tip = _tip_rotation()
    x_t, y_t, z_t = r_tip[:, 0], r_tip[:, 1], r_tip[:, 2]
    verts = []
    for dz, thick in ((-CHISEL_BLADE_LENGTH, CHISEL_BLADE_THICKNESS), (0.0, CHISEL_EDGE)):
        for dy in (-CHISEL_BLADE_WIDTH / 2, CHISEL_BLADE_WIDTH / 2):
            for dx in (0.0, thick):
                verts.append((CHISEL_TIP + dz * z_t + dy * y_t + dx * x_t).tolist())
    wedge = c.createCollisionShape(p.GEOM_MESH, vertices=verts)
    shaft_len = 0.12 - CHISEL_BLADE_LENGTH
    shaft_center = np.array([0, 0, 0.04]) + z_t * (shaft_len / 2)
    shaft_quat = quat_from_matrix(r_tip)
    shaft = c.createCollisionShape(p.GEOM_BOX, halfExtents=[0.005, 0.008, shaft_len / 2],
                                   collisionFramePosition=shaft_center.tolist(),
                                   collisionFrameOrientation=shaft_quat)
    vis_wedge = c.createVisualShape(p.GEOM_MESH, vertices=verts, indices=_box_indices(), rgbaColor=[0.8, 0.8, 0.85, 1])
    body = c.createMultiBody(
        baseMass=CHISEL_MASS, baseCollisionShapeIndex=wedge, baseVisualShapeIndex=vis_wedge,
        linkMasses=[CHISEL_SHAFT_MASS], linkCollisionShapeIndices=[shaft],
        linkVisualShapeIndices=[c.createVisualShape(p.GEOM_BOX, halfExtents=[0.005, 0.008, shaft_len / 2],
                                                    visualFramePosition=shaft_center.tolist(),
                                                    visualFrameOrientation=shaft_quat,
                                                    rgbaColor=[0.5, 0.5, 0.55, 1])],
        linkPositions=[[0, 0, 0]], linkOrientations=[[0, 0, 0, 1]], linkInertialFramePositions=[[0, 0, 0]],
        linkInertialFrameOrientations=[[0, 0, 0, 1]], linkParentIndices=[0], linkJointTypes=[p.JOINT_FIXED],
        linkJointAxis=[[0, 0, 1]])
    # the cranked tool: mass well off the flange axis (COM kept at the sensor: no torque offset to model)
    c.changeDynamics(body, -1, collisionMargin=0.0, lateralFriction=0.25, localInertiaDiagonal=[2e-3, 2e-3, 1.5e-3])
    # the whole tool hangs on the F/T: blade body and shaft link
    return ChiselBody(body=body, mass=CHISEL_MASS + CHISEL_SHAFT_MASS, tip_in_body=CHISEL_TIP.copy())


def _box_indices() -> list[int]:
    """Triangle indices of an 8-vertex hexahedron ordered (z, y, x) bit-wise as in ``build_chisel``."""
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    out: list[int] = []
    for a, b, cc, d in faces:
        out += [a, b, cc, a, cc, d, a, cc, b, a, d, cc]  # both windings: visible from either side
    return out


@dataclass
class GripperBody:
    body: int
    fingers: tuple[int, int]  # joint (= link) indices
    mass: float


def build_gripper(c: p, max_width: float) -> GripperBody:
    """A palm with two prismatic fingers opening along the flange y axis; frame = iiwa_flange."""
    palm_col = c.createCollisionShape(p.GEOM_BOX, halfExtents=[0.03, 0.05, PALM_LENGTH / 2 - 0.01],
                                      collisionFramePosition=[0, 0, PALM_LENGTH / 2])
    palm_vis = c.createVisualShape(p.GEOM_BOX, halfExtents=[0.03, 0.05, PALM_LENGTH / 2 - 0.01],
                                   visualFramePosition=[0, 0, PALM_LENGTH / 2], rgbaColor=[0.2, 0.2, 0.22, 1])
    half = [0.012, 0.004, FINGER_LENGTH / 2]
    z_f = FINGER_TIP_Z - FINGER_LENGTH / 2
    cols, viss, poss, axes = [], [], [], []
    for sign in (1.0, -1.0):
        # the finger's inner face sits at y = sign * joint_position
        cols.append(c.createCollisionShape(p.GEOM_BOX, halfExtents=half,
                                           collisionFramePosition=[0, sign * half[1], 0]))
        viss.append(c.createVisualShape(p.GEOM_BOX, halfExtents=half, visualFramePosition=[0, sign * half[1], 0],
                                        rgbaColor=[0.1, 0.1, 0.1, 1]))
        poss.append([0, 0, z_f])
        axes.append([0, sign, 0])
    body = c.createMultiBody(
        baseMass=GRIPPER_MASS, baseCollisionShapeIndex=palm_col, baseVisualShapeIndex=palm_vis,
        linkMasses=[FINGER_MASS, FINGER_MASS], linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss,
        linkPositions=poss, linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 0],
        linkJointTypes=[p.JOINT_PRISMATIC] * 2, linkJointAxis=axes)
    for j in (0, 1):
        c.changeDynamics(body, j, lateralFriction=1.0, jointLowerLimit=0.0, jointUpperLimit=max_width / 2,
                         jointLimitForce=200.0)
        c.resetJointState(body, j, max_width / 2)
    c.changeDynamics(body, -1, localInertiaDiagonal=[2e-3, 2e-3, 1e-3])
    return GripperBody(body=body, fingers=(0, 1), mass=GRIPPER_MASS + 2 * FINGER_MASS)


@dataclass
class SheetBody:
    body: int
    flap_links: list[int]
    rest_z: float  # sheet mid-plane height at rest
    mass: float


def _extrude(outline: np.ndarray, z0: float, z1: float) -> list[list[float]]:
    return [[float(x), float(y), z] for z in (z0, z1) for x, y in outline]


def _shrink(outline: np.ndarray, d: float) -> np.ndarray:
    """Move a convex outline's vertices ``d`` towards its centroid (approximates an inward offset)."""
    centre = outline.mean(axis=0)
    vec = outline - centre
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    return centre + vec * np.maximum(norm - d, 0.2 * norm) / np.maximum(norm, 1e-12)


def _fan_indices(n: int) -> list[int]:
    idx: list[int] = []
    for k in range(1, n - 1):
        idx += [0, k, k + 1, n, n + k + 1, n + k]
    for k in range(n):
        a, b = k, (k + 1) % n
        idx += [a, b, n + b, a, n + b, n + a]
    back = [v for k in range(0, len(idx), 3) for v in (idx[k], idx[k + 2], idx[k + 1])]
    return idx + back  # both windings: visible from either side


def build_sheet(c: p, layout: SheetLayout, cfg: SheetConfig, position: np.ndarray, yaw: float, *, dt: float,
                color: tuple[float, float, float, float] = (0.75, 0.78, 0.82, 1.0)) -> SheetBody:
    """The sheet: a centre plate (base) plus one flap link per magnet on a revolute hinge.

    ``position`` is the sheet frame origin in the world at rest (mid-plane height), ``yaw`` its rotation.
    Collision meshes are thin (0.1 mm) hulls with pybullet's 1 mm margin around them, so the effective
    collision thickness is about 2 mm while the flap bottom stays ``standoff`` above the substrate.
    Explicit spring torques are stable at step ``dt`` only when (omega dt)^2 < 4 - 2 c dt / I: every flap
    inertia is raised to at least twice what that needs for the stiffest mode (k + 4 kc) and for the damping.
    """
    h_mesh = max(cfg.collision_thickness - 2 * MESH_MARGIN, 1e-4)
    rho_t = cfg.density * cfg.thickness
    from dpaftg_ctrl.drivers.sim.geometry import _convex_hull, polygon_area

    inner_hull = _convex_hull(layout.inner)
    plate_col = c.createCollisionShape(p.GEOM_MESH, vertices=_extrude(inner_hull, -h_mesh / 2, h_mesh / 2))
    half_vis = cfg.thickness / 2
    plate_vis = c.createVisualShape(p.GEOM_MESH, vertices=_extrude(inner_hull, -half_vis, half_vis),
                                    indices=_fan_indices(len(inner_hull)), rgbaColor=list(color))
    plate_mass = max(rho_t * abs(polygon_area(layout.inner)), 1e-3)
    link_masses, cols, viss, poss, inert_pos, axes = [], [], [], [], [], []
    for flap in layout.flaps:
        local = flap.outline - flap.hinge  # the link frame sits on the hinge
        shrunk = _shrink(local, MESH_MARGIN)
        cols.append(c.createCollisionShape(p.GEOM_MESH, vertices=_extrude(shrunk, -h_mesh / 2, h_mesh / 2)))
        viss.append(c.createVisualShape(p.GEOM_MESH, vertices=_extrude(local, -half_vis, half_vis),
                                        indices=_fan_indices(len(local)), rgbaColor=list(color)))
        link_masses.append(max(rho_t * abs(polygon_area(flap.outline)), 1e-4))
        poss.append([float(flap.hinge[0]), float(flap.hinge[1]), 0.0])
        inert_pos.append([float(v) for v in local.mean(axis=0)] + [0.0])
        axes.append([float(flap.axis[0]), float(flap.axis[1]), 0.0])
    n = len(layout.flaps)
    quat = c.getQuaternionFromEuler([0, 0, yaw])
    body = c.createMultiBody(
        baseMass=plate_mass, baseCollisionShapeIndex=plate_col, baseVisualShapeIndex=plate_vis,
        basePosition=position.tolist(), baseOrientation=quat,
        linkMasses=link_masses, linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss,
        linkPositions=poss, linkOrientations=[[0, 0, 0, 1]] * n, linkInertialFramePositions=inert_pos,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
        linkJointTypes=[p.JOINT_REVOLUTE] * n, linkJointAxis=axes)
    c.changeDynamics(body, -1, lateralFriction=cfg.friction, linearDamping=0.0,
                     angularDamping=0.0)
    k_max = cfg.hinge_stiffness + 4 * cfg.hinge_coupling
    i_min = 2.0 * max(k_max * dt * dt, 4.0 * cfg.hinge_damping * dt)
    for j in range(n):
        info = c.getDynamicsInfo(body, j)
        inertia = [max(v * cfg.hinge_inertia_scale, i_min) for v in info[2]]
        c.changeDynamics(body, j, localInertiaDiagonal=inertia, lateralFriction=cfg.friction, linearDamping=0.0,
                         angularDamping=0.0, jointDamping=0.0, jointLowerLimit=-0.3, jointUpperLimit=2.5)
    c.setJointMotorControlArray(body, list(range(n)), p.VELOCITY_CONTROL, forces=[0.0] * n)
    total = plate_mass + sum(link_masses)
    return SheetBody(body=body, flap_links=list(range(n)), rest_z=float(position[2]), mass=total)
