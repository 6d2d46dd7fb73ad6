"""Calibration from short recordings: pivot calibration of a tool tip, MoCap-to-world from touched points.

- Pivot: the tool tip rests in a divot while the rigid body is turned about it. Every frame satisfies
  R_i t + p_i = c (t: the tip in the body frame, c: the divot in the MoCap frame); the least-squares solution of
  [R_i, -I] [t; c] = -p_i gives both, and the residual |R_i t + p_i - c| per frame says how well it held.
  Only the tip's position comes from a pivot; the tool frame's orientation in the body frame stays as given
  (CAD or the rigid body's definition in Motive).
- Touched points: three or more points known in the cell's world frame (the robot's tool tip placed on them,
  world = forward kinematics; or surveyed fixtures) and measured in the MoCap frame (the tracked tip or a
  marker on them). Kabsch gives world <- MoCap; the residual per point is reported.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dpaftg_ctrl.mocap.tracks import kabsch, quat_to_matrix

__all__ = ["PivotResult", "PointsResult", "fit_points", "pivot_calibration", "read_points"]


@dataclass
class PivotResult:
    tip_in_body: np.ndarray  # (3,) m
    pivot_in_mocap: np.ndarray  # (3,) m
    residual_rms_m: float
    residual_max_m: float
    frames: int
    rotation_spread_rad: float  # how far the body was turned (a small spread makes the fit ill-posed)


@dataclass
class PointsResult:
    world_from_mocap: np.ndarray  # 4x4
    residuals_m: dict[str, float]
    residual_rms_m: float


def pivot_calibration(position: np.ndarray, quat_xyzw: np.ndarray) -> PivotResult:
    ok = np.all(np.isfinite(position), axis=1) & np.all(np.isfinite(quat_xyzw), axis=1)
    p, r = position[ok], quat_to_matrix(quat_xyzw[ok])
    n = len(p)
    if n < 10:
        raise ValueError(f"pivot calibration needs at least 10 tracked frames, got {n}")
    a = np.zeros((3 * n, 6))
    a[:, :3] = r.reshape(3 * n, 3)
    a[:, 3:] = -np.tile(np.eye(3), (n, 1))
    x, *_ = np.linalg.lstsq(a, -p.reshape(-1), rcond=None)
    tip, centre = x[:3], x[3:]
    res = np.linalg.norm(r @ tip + p - centre, axis=1)
    mean_r = r.mean(axis=0)
    u, _, vt = np.linalg.svd(mean_r)
    r_mean = u @ vt
    spread = float(np.max(np.arccos(np.clip((np.trace(np.einsum("ij,njk->nik", r_mean.T, r), axis1=1, axis2=2)
                                              - 1) / 2, -1, 1))))
    if spread < 0.2:
        raise ValueError(f"pivot calibration: the body turned by {spread:.2f} rad only; turn it by at least "
                         "0.2 rad (better 0.5) about the tip")
    return PivotResult(tip, centre, float(np.sqrt(np.mean(res ** 2))), float(res.max()), n, spread)


def read_points(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """CSV with header ``name,world_x,world_y,world_z,mocap_x,mocap_y,mocap_z`` (m)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    head = [c.strip() for c in rows[0]] if rows else []
    need = ["name", "world_x", "world_y", "world_z", "mocap_x", "mocap_y", "mocap_z"]
    if head != need:
        raise ValueError(f"{path}:1: header must be {','.join(need)}, got {','.join(head)}")
    names, world, mocap = [], [], []
    for i, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            vals = [float(v) for v in row[1:7]]
        except ValueError as exc:
            raise ValueError(f"{path}:{i}: not a number ({exc})") from None
        if len(vals) != 6:
            raise ValueError(f"{path}:{i}: expected 7 values")
        names.append(row[0].strip())
        world.append(vals[:3])
        mocap.append(vals[3:])
    return names, np.array(world), np.array(mocap)


def fit_points(names: list[str], world: np.ndarray, mocap: np.ndarray) -> PointsResult:
    if len(names) < 3:
        raise ValueError(f"MoCap-to-world needs at least 3 touched points, got {len(names)}")
    centred = mocap - mocap.mean(axis=0)
    if np.linalg.matrix_rank(centred, tol=1e-3) < 2:
        raise ValueError("the touched points are (nearly) collinear: the rotation is not determined")
    rot, p, rms = kabsch(mocap, world)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, p
    res = np.linalg.norm(mocap @ rot.T + p - world, axis=1)
    return PointsResult(out, {n: float(v) for n, v in zip(names, res, strict=True)}, rms)
