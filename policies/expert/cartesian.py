"""Differential inverse kinematics for the scripted expert: a tool-frame pose target -> joint velocities.

qd = J^+ [k_p (p* - p) + v_ff; k_r log(R* R^T)] + N (k_n (q_home - q)), damped least squares, clipped to a
share of the velocity limits. Gains are rates (1/s), independent of the control rate.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from dpaftg_ctrl.robot_model import RobotModel

__all__ = ["CartesianController", "gripper_rotation", "tool_rotation", "unit"]


def unit(v: np.ndarray) -> np.ndarray:
    return v / max(math.sqrt(v.dot(v)), 1e-12)  # np.linalg.norm's own arithmetic, without its checks


def tool_rotation(heading: np.ndarray, attack: float, roll: float = 0.0) -> np.ndarray:
    """World <- chisel_tip rotation: z along the shaft, pointing along ``heading`` (xy) pitched ``attack`` rad
    down; x perpendicular to it, up (the flange side of the cranked tool); ``roll`` about z."""
    h = np.array([heading[0], heading[1], 0.0])
    h /= math.sqrt(h.dot(h))
    ca, sa = np.cos(attack), np.sin(attack)
    z = np.array([h[0] * ca, h[1] * ca, -sa])
    x = np.array([h[0] * sa, h[1] * sa, ca])
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    rot = np.array(((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2])))  # columns x, y, z
    if roll:
        c, s = np.cos(roll), np.sin(roll)
        rot = rot @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return rot


def gripper_rotation(normal: np.ndarray, tilt: float = 0.0, near: np.ndarray | None = None) -> np.ndarray:
    """World <- gripper_tcp: z (the approach) down, y (the opening axis) along +-the edge normal (the sign
    nearer ``near``, the current y axis: the fingers are symmetric), tilted about the edge tangent so that
    the inner finger rides a little higher than the outer one."""
    n = np.array([normal[0], normal[1], 0.0])
    n = unit(n)
    if near is not None and float(np.dot(n, near)) < 0:
        n, tilt = -n, -tilt
    z = np.array([0.0, 0.0, -1.0])
    y = n
    x = np.array([-y[1], y[0], 0.0])  # y x z
    rot = np.array(((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2])))  # columns x, y, z
    if tilt:
        c, s = math.cos(tilt), math.sin(tilt)
        rot = rot @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return rot


class CartesianController:
    def __init__(self, model: RobotModel, frame: str, q_home: np.ndarray, *, k_pos: float = 12.0,
                 k_rot: float = 8.0, k_null: float = 1.0, damping: float = 1e-3, speed_share: float = 0.6):
        self.model = model
        self.frame = model.frame_id(frame)
        self.q_home = np.asarray(q_home, dtype=np.float64)
        self.k_pos, self.k_rot, self.k_null = k_pos, k_rot, k_null
        self.damping = damping
        self.qd_max = model.limits.qd_max * speed_share
        self._q: np.ndarray | None = None
        self._damp = damping * np.eye(6)
        self._eye = np.eye(model.dof)
        self._pose: np.ndarray | None = None
        self._q_in: np.ndarray | None = None  # the (read-only) array ``_q`` was copied from
        self._frames: dict[str, int] = {}

    def _update(self, q: np.ndarray) -> None:
        """Forward kinematics once per configuration (the expert asks several questions about one q a tick)."""
        if self._q is not None and ((q is self._q_in and not q.flags.writeable) or np.array_equal(q, self._q)):
            return
        self.model.update(q)
        self._q = np.array(q, dtype=np.float64)
        self._q_in = q
        self._pose = None

    def pose(self, q: np.ndarray) -> np.ndarray:
        self._update(q)
        if self._pose is None:
            self._pose = self.model.frame_pose(self.frame)
        return self._pose.copy()

    def frame_rotation(self, q: np.ndarray, frame: str) -> np.ndarray:
        """World rotation of another frame of the same arm at ``q``."""
        self._update(q)
        fid = self._frames.get(frame)
        if fid is None:
            fid = self._frames[frame] = self.model.frame_id(frame)
        return self.model.frame_rotation(fid)

    def velocities(self, q: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray,
                   v_ff: np.ndarray | None = None, *, max_lin: float = 0.25, w_ff: np.ndarray | None = None
                   ) -> np.ndarray:
        """Joint velocities driving the frame to the target pose: proportional on the position (capped at
        ``max_lin``) and the orientation error, plus the feed-forward velocities ``v_ff`` and ``w_ff`` (world,
        m/s and rad/s) of a moving target; the null space pulls toward the home posture."""
        pose = self.pose(q)
        err_p = target_pos - pose[:3, 3]
        v = self.k_pos * err_p
        n = math.sqrt(v.dot(v))
        if n > max_lin:
            v *= max_lin / n
        if v_ff is not None:
            v = v + v_ff
        w = self.k_rot * pin.log3(target_rot @ pose[:3, :3].T)
        if w_ff is not None:
            w = w + w_ff
        jac = self.model.frame_jacobian(self.frame)
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + self._damp)
        qd = pinv @ np.concatenate([v, w])
        null = self._eye - pinv @ jac
        qd += null @ (self.k_null * (self.q_home - q))
        scale = np.max(np.abs(qd) / self.qd_max)
        if scale > 1:
            qd /= scale
        return qd
