"""Differential inverse kinematics of one arm along a tool-pose track, inside the cell's limits.

Per control step (``dt``) a small QP finds the joint step ``dq`` that best reaches the next target pose:

    min  |W (J dq - e)|^2 + w_post |dq - k_post dt (q_post - q)|^2
    s.t. q_min + margin <= q + dq <= q_max - margin          (joint position)
         |dq| <= qd_max dt,  |dq - qd_prev dt| <= a dt^2     (velocity, acceleration)
         dq / dt <= sqrt(2 a (distance to the limit - a dt^2 / 8))   (can still brake before a limit)
         lo <= p + J_p dq <= hi                              (tool point in its workspace box, when inside)

with ``e`` the pose error (position; orientation as log(R_target R^T) scaled by ``rotation_weight_m``),
repeated ``iterations`` times (Gauss-Newton) inside the same step's bounds. The posture term resolves the
redundancy of the 7-joint arm toward a stated posture, warm-starting each step from the previous one. The
bounds are the safety shield's own (velocity fraction, acceleration limit, position margin, workspace), so an
imported trajectory is one the shield would pass unchanged. The QP is solved with DAQP through qpsolvers (the
core's own dependency; ``dpaftg_ctrl.safety`` is not used here).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dpaftg_ctrl.robot_model import RobotModel

__all__ = ["DifferentialIK", "IKLimits", "IKTrack", "pose_error"]


def pose_error(target: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position error (3,), rotation error vector (3,)) of ``pose`` toward ``target``, world axes."""
    import pinocchio as pin

    return target[:3, 3] - pose[:3, 3], np.asarray(pin.log3(target[:3, :3] @ pose[:3, :3].T))


@dataclass(frozen=True)
class IKLimits:
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    qdd_max: np.ndarray
    workspace: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_cell(cls, model: RobotModel, safety: object, robot: str) -> IKLimits:
        """The shield's limits for ``robot`` from a cell's ``safety`` section."""
        margin = float(safety.position_margin)  # type: ignore[attr-defined]
        acc = np.broadcast_to(np.asarray(safety.acceleration_limit, dtype=np.float64),  # type: ignore[attr-defined]
                              (model.dof,)).copy()
        box = safety.workspace.get(robot)  # type: ignore[attr-defined]
        ws = None if box is None else (np.array(box.min, dtype=np.float64), np.array(box.max, dtype=np.float64))
        return cls(model.limits.q_min + margin, model.limits.q_max - margin,
                   model.limits.qd_max * float(safety.velocity_fraction), acc, ws)  # type: ignore[attr-defined]


@dataclass
class IKTrack:
    """The solved trajectory: ``q[k]`` reaches ``targets[k]``; ``command[k] = (q[k+1] - q[k]) / dt``."""

    q: np.ndarray  # (N, dof)
    command: np.ndarray  # (N, dof) joint-velocity commands (last row 0)
    position_error: np.ndarray  # (N,) m at the tool point
    rotation_error: np.ndarray  # (N,) rad
    active: list[list[str]] = field(default_factory=list)  # per step: limits that were binding
    initial_error: tuple[float, float] = (0.0, 0.0)


class DifferentialIK:
    def __init__(self, model: RobotModel, frame: str, limits: IKLimits, dt: float, posture: np.ndarray, *,
                 posture_weight: float = 1e-3, posture_gain: float = 1.0, iterations: int = 3,
                 rotation_weight_m: float = 0.1, solver: str = "daqp") -> None:
        self.model = model
        self.fid = model.frame_id(frame)
        self.frame = frame
        self.limits = limits
        self.dt = float(dt)
        self.posture = np.asarray(posture, dtype=np.float64)
        self.posture_weight = float(posture_weight)
        self.posture_gain = float(posture_gain)
        self.iterations = int(iterations)
        self.w = np.array([1.0, 1.0, 1.0, rotation_weight_m, rotation_weight_m, rotation_weight_m])
        self.solver = solver

    def _fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.model.update(q)
        return self.model.frame_pose(self.fid), self.model.frame_jacobian(self.fid)

    def _qp(self, jac: np.ndarray, err: np.ndarray, q: np.ndarray, *, lb: np.ndarray, ub: np.ndarray,
            rows: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        from qpsolvers import solve_qp

        wj = self.w[:, None] * jac
        we = self.w * err
        post = self.posture_gain * self.dt * (self.posture - q)
        p_mat = wj.T @ wj + self.posture_weight * np.eye(len(q))
        c = -(wj.T @ we) - self.posture_weight * post
        g, h = rows if rows is not None else (None, None)
        x = solve_qp(p_mat, c, g, h, lb=lb, ub=ub, solver=self.solver)
        if x is None and rows is not None:  # the workspace rows made it infeasible: keep the joint bounds
            x = solve_qp(p_mat, c, lb=lb, ub=ub, solver=self.solver)
        if x is None or not np.all(np.isfinite(x)):
            x = np.clip(np.linalg.solve(p_mat, -c), lb, ub)
        return np.asarray(x, dtype=np.float64)

    def solve_initial(self, target: np.ndarray, q_seed: np.ndarray, iterations: int = 300) -> tuple[np.ndarray,
                                                                                                   float, float]:
        """Converge onto ``target`` from ``q_seed`` within the position limits only (the arm is placed there
        before the episode starts). Returns q, position error (m), rotation error (rad)."""
        lim = self.limits
        q = np.clip(np.asarray(q_seed, dtype=np.float64), lim.q_min, lim.q_max)
        step = 0.2
        for _ in range(iterations):
            pose, jac = self._fk(q)
            dp, dr = pose_error(target, pose)
            if np.linalg.norm(dp) < 1e-6 and np.linalg.norm(dr) < 1e-5:
                break
            err = np.concatenate([dp, dr])
            lb = np.maximum(lim.q_min - q, -step)
            ub = np.minimum(lim.q_max - q, step)
            q = q + self._qp(jac, err, q, lb=lb, ub=ub, rows=None)
        pose = self._fk(q)[0]
        dp, dr = pose_error(target, pose)
        return q, float(np.linalg.norm(dp)), float(np.linalg.norm(dr))

    def _bounds(self, q: np.ndarray, qd_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        lim, dt = self.limits, self.dt
        a = lim.qdd_max
        v = lim.qd_max * dt
        acc_lo, acc_hi = qd_prev * dt - a * dt * dt, qd_prev * dt + a * dt * dt
        d_hi = np.maximum(lim.q_max - q - a * dt * dt / 8, 0.0)
        d_lo = np.maximum(q - lim.q_min - a * dt * dt / 8, 0.0)
        brake_hi, brake_lo = np.sqrt(2 * a * d_hi) * dt, -np.sqrt(2 * a * d_lo) * dt
        parts_hi = {"position": lim.q_max - q, "velocity": v, "acceleration": acc_hi, "braking": brake_hi}
        parts_lo = {"position": lim.q_min - q, "velocity": -v, "acceleration": acc_lo, "braking": brake_lo}
        ub = np.minimum.reduce(list(parts_hi.values()))
        lb = np.maximum.reduce(list(parts_lo.values()))
        empty = lb > ub
        if np.any(empty):  # the acceleration box conflicts with a position or braking bound: position wins
            soft_hi = np.minimum.reduce([parts_hi["position"], v, brake_hi])
            soft_lo = np.maximum.reduce([parts_lo["position"], -v, brake_lo])
            ub = np.where(empty, np.maximum(soft_hi, soft_lo), ub)
            lb = np.where(empty, np.minimum(soft_lo, soft_hi), lb)
        return lb, ub, {**{f"{k}+": val for k, val in parts_hi.items()},
                        **{f"{k}-": val for k, val in parts_lo.items()}}

    def track(self, targets: np.ndarray, q0: np.ndarray) -> IKTrack:
        """Solve the whole track; ``q0`` is the seed of the first target's full IK."""
        n = len(targets)
        dof = self.model.dof
        q_out = np.empty((n, dof))
        pos_err = np.empty(n)
        rot_err = np.empty(n)
        active: list[list[str]] = []
        q, e_p, e_r = self.solve_initial(targets[0], q0)
        q_out[0], pos_err[0], rot_err[0] = q, e_p, e_r
        active.append([])
        qd_prev = np.zeros(dof)
        lim = self.limits
        for k in range(1, n):
            lb, ub, parts = self._bounds(q, qd_prev)
            dq = np.zeros(dof)
            for _ in range(self.iterations):
                pose, jac = self._fk(q + dq)
                dp, dr = pose_error(targets[k], pose)
                err = np.concatenate([dp, dr])
                if np.linalg.norm(dp) < 1e-7 and np.linalg.norm(dr) < 1e-6:
                    break
                rows = None
                if lim.workspace is not None:
                    lo, hi = lim.workspace
                    p = pose[:3, 3]
                    if np.all(p >= lo) and np.all(p <= hi):
                        jp = jac[:3]
                        rows = (np.vstack([jp, -jp]), np.concatenate([hi - p, p - lo]))
                dq = dq + self._qp(jac, err, q + dq, lb=lb - dq, ub=ub - dq, rows=rows)
            dq = np.clip(dq, lb, ub)
            q = q + dq
            qd_prev = dq / self.dt
            pose = self._fk(q)[0]
            dp, dr = pose_error(targets[k], pose)
            q_out[k], pos_err[k], rot_err[k] = q, np.linalg.norm(dp), np.linalg.norm(dr)
            tol = 1e-9
            binding = []
            for name, val in parts.items():
                hit = np.flatnonzero(np.abs(dq - val) < tol + 1e-6 * np.abs(val))
                binding += [f"{name.rstrip('+-')}:{j + 1}" for j in hit]
            if lim.workspace is not None:
                p = pose[:3, 3]
                lo, hi = lim.workspace
                if np.any(p <= lo + 1e-6) or np.any(p >= hi - 1e-6):
                    binding.append("workspace box")
            active.append(sorted(set(binding)))
        command = np.zeros((n, dof))
        command[:-1] = np.diff(q_out, axis=0) / self.dt
        return IKTrack(q_out, command, pos_err, rot_err, active, (float(pos_err[0]), float(rot_err[0])))
