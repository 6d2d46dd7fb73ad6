"""The KUKA LBR iiwa 7 R800 model, shared by the simulation, the scripted expert and the safety shield.

One URDF (``iiwa7.urdf``, written by ``tools/make_iiwa7_urdf.py``) holds the arm, its flange and the tool
frames of both tools of the cell (``ft_sensor``, ``chisel_tip``, ``gripper_tcp``). :class:`RobotModel` wraps
Pinocchio around it for one arm placed in the world by its base pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin

__all__ = ["TOOL_FRAMES", "JointLimits", "RobotModel", "pose_matrix", "urdf_path"]

TOOL_FRAMES = ("iiwa_flange", "ft_sensor", "chisel_tip", "gripper_tcp")


def urdf_path(name: str = "iiwa7") -> Path:
    """Filesystem path of a packaged URDF (works for regular and editable installs)."""
    path = Path(str(resources.files("dpaftg_ctrl.robot_model") / f"{name}.urdf"))
    if not path.is_file():
        raise FileNotFoundError(f"no packaged URDF named '{name}' ({path})")
    return path


def pose_matrix(xyz: np.ndarray | tuple[float, float, float],
                rpy: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """4x4 homogeneous transform from a translation and URDF roll-pitch-yaw (fixed axes x, y, z)."""
    out = np.eye(4)
    out[:3, :3] = pin.rpy.rpyToMatrix(np.asarray(rpy, dtype=np.float64))
    out[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return out


@dataclass(frozen=True)
class JointLimits:
    """Joint limits of one arm: position (rad), velocity (rad/s), torque (N m)."""

    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    tau_max: np.ndarray


@lru_cache(maxsize=4)
def _load(name: str) -> pin.Model:
    return pin.buildModelFromUrdf(str(urdf_path(name)))


class RobotModel:
    """Kinematics of one arm placed at ``base`` (4x4, world <- robot base).

    Not thread-safe: each thread (or each user) should own its RobotModel (they share the parsed model).
    Call ``update(q)`` once per tick, then read any number of frame poses and Jacobians for that q.
    """

    def __init__(self, base: np.ndarray | None = None, name: str = "iiwa7") -> None:
        self.name = name
        self.model: pin.Model = _load(name).copy()  # own copy: gravity() sets model.gravity
        self.data: pin.Data = self.model.createData()
        self.base = np.eye(4) if base is None else np.asarray(base, dtype=np.float64).copy()
        if self.base.shape != (4, 4):
            raise ValueError(f"RobotModel: base must be a 4x4 transform, got {self.base.shape}")
        self._base_R = self.base[:3, :3].copy()
        self._base_p = self.base[:3, 3].copy()
        self.dof = int(self.model.nq)
        self.joint_names = [str(n) for n in self.model.names[1:]]
        self.limits = JointLimits(
            q_min=np.array(self.model.lowerPositionLimit, dtype=np.float64),
            q_max=np.array(self.model.upperPositionLimit, dtype=np.float64),
            qd_max=np.array(self.model.velocityLimit, dtype=np.float64),
            tau_max=np.array(self.model.effortLimit, dtype=np.float64),
        )
        self._q = np.full(self.dof, np.nan)

    def frame_id(self, frame: str) -> int:
        if not self.model.existFrame(frame):
            known = [f.name for f in self.model.frames]
            raise KeyError(f"{self.name}: no frame '{frame}'; known frames: {known}")
        return int(self.model.getFrameId(frame))

    def update(self, q: np.ndarray) -> None:
        """Forward kinematics and joint Jacobians for configuration ``q`` (cached for the frame queries)."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.dof,):
            raise ValueError(f"{self.name}: q must have {self.dof} values, got {q.shape}")
        pin.computeJointJacobians(self.model, self.data, q)  # also runs forward kinematics
        pin.updateFramePlacements(self.model, self.data)
        self._q = q.copy()

    def update_poses(self, q: np.ndarray) -> None:
        """Forward kinematics and frame placements only (no Jacobians): enough for ``frame_pose`` and
        ``frame_position``; ``frame_jacobian`` needs ``update``."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.dof,):
            raise ValueError(f"{self.name}: q must have {self.dof} values, got {q.shape}")
        pin.framesForwardKinematics(self.model, self.data, q)
        self._q = q.copy()

    def frame_pose(self, frame: str | int) -> np.ndarray:
        """4x4 world pose of ``frame`` at the last ``update``."""
        fid = frame if isinstance(frame, int) else self.frame_id(frame)
        m = self.data.oMf[fid]
        out = np.eye(4)
        out[:3, :3] = self._base_R @ m.rotation
        out[:3, 3] = self._base_R @ m.translation + self._base_p
        return out

    def frame_rotation(self, frame: str | int) -> np.ndarray:
        """3x3 world rotation of ``frame`` at the last ``update`` (``frame_pose(frame)[:3, :3]``, cheaper)."""
        fid = frame if isinstance(frame, int) else self.frame_id(frame)
        return self._base_R @ self.data.oMf[fid].rotation

    def frame_position(self, frame: str | int) -> np.ndarray:
        fid = frame if isinstance(frame, int) else self.frame_id(frame)
        return self._base_R @ self.data.oMf[fid].translation + self._base_p

    def frame_jacobian(self, frame: str | int) -> np.ndarray:
        """6 x dof Jacobian of ``frame``: [linear; angular] velocity of the frame origin in world axes."""
        fid = frame if isinstance(frame, int) else self.frame_id(frame)
        jac = pin.getFrameJacobian(self.model, self.data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        out = np.empty((6, self.dof))
        out[:3] = self._base_R @ jac[:3]
        out[3:] = self._base_R @ jac[3:]
        return out

    def forward(self, q: np.ndarray, frame: str = "iiwa_flange") -> np.ndarray:
        """Convenience: ``update(q)`` then ``frame_pose(frame)``."""
        self.update(q)
        return self.frame_pose(frame)

    def gravity(self, q: np.ndarray, g: float = 9.81) -> np.ndarray:
        """Joint torques (N m) that hold the arm (without tool) against gravity, base orientation included."""
        self.model.gravity.linear = self._base_R.T @ np.array([0.0, 0.0, -g])
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=np.float64)))

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        return rng.uniform(self.limits.q_min + margin, self.limits.q_max - margin)
