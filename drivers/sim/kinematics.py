"""Forward kinematics by the simulator itself (PyBullet), independent of the Pinocchio model.

Used where a truth must not share code with what it checks: the synthetic MoCap takes made from simulated
episodes (``dpaftg_ctrl.mocap.synthetic``) take their tool poses from here, and the import solves them back
with the Pinocchio-based IK.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from dpaftg_ctrl.drivers.sim.bodies import quat_from_matrix
from dpaftg_ctrl.drivers.sim.client import PhysicsClient
from dpaftg_ctrl.robot_model import urdf_path

__all__ = ["link_poses"]


def link_poses(base: np.ndarray, q: np.ndarray, link: str, model: str = "iiwa7") -> np.ndarray:
    """World poses (N, 4, 4) of URDF ``link`` of an arm at ``base`` (4x4, world <- base) for joints ``q``
    (N, dof), from a PyBullet DIRECT client of its own (opened and closed here)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    c = PhysicsClient(p.DIRECT)
    try:
        body = c.loadURDF(str(urdf_path(model)), basePosition=base[:3, 3].tolist(),
                          baseOrientation=quat_from_matrix(base[:3, :3]), useFixedBase=True)
        joints, links = [], {}
        for j in range(c.getNumJoints(body)):
            info = c.getJointInfo(body, j)
            links[info[12].decode()] = j
            if info[2] == p.JOINT_REVOLUTE:
                joints.append(j)
        if link not in links:
            raise KeyError(f"no link '{link}' in {urdf_path(model).name} (links: {sorted(links)})")
        if q.shape[1] != len(joints):
            raise ValueError(f"q has {q.shape[1]} columns, the URDF {len(joints)} revolute joints")
        out = np.tile(np.eye(4), (len(q), 1, 1))
        for k, qk in enumerate(q):
            for j, v in zip(joints, qk, strict=True):
                c.resetJointState(body, j, float(v), 0.0)
            pos, orn = c.getLinkState(body, links[link], computeForwardKinematics=True)[4:6]
            out[k, :3, :3] = np.asarray(c.getMatrixFromQuaternion(orn)).reshape(3, 3)
            out[k, :3, 3] = pos
        return out
    finally:
        c.disconnect()
