"""Minimum distance between two arms, as capsules, linearised into soft barrier rows.

Each arm is a chain of capsules between points of its model (a static shoulder from the base to joint 2,
upper arm joint 2 -> 4, forearm 4 -> 6, wrist and tool 6 -> tool point). Every segment lies on the axis of
the joint named as its carrier, so a point p on it moves as a point of that joint's child link:
``v_p = J_lin qd + omega x (p - o)``. For the closest capsule pairs (vectorised segment-segment distance)
the rows are ``n . (v_b - v_a) >= -rate (d - r_a - r_b - d_min)``, n the unit vector from a to b.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from dpaftg_ctrl.safety.context import ArmKinematics, TickContext
from dpaftg_ctrl.safety.limits.base import Limit, barrier_rate
from dpaftg_ctrl.safety.rows import INACTIVE, Rows

__all__ = ["ArmDistance", "Capsule", "iiwa_capsules", "segment_distances"]


@dataclass(frozen=True)
class Capsule:
    """Segment between the origins of two model frames, inflated by ``radius``; ``carrier`` is the frame
    whose motion the whole segment follows (None: the segment is fixed in the base)."""

    name: str
    start: str
    end: str
    radius: float
    carrier: str | None


def iiwa_capsules(tool_frame: str, tool_radius: float = 0.06) -> tuple[Capsule, ...]:
    """Capsules of the iiwa 7 model (radii of the URDF's collision cylinders)."""
    return (
        Capsule("shoulder", "iiwa_link_0", "iiwa_joint_2", 0.09, None),
        Capsule("upper_arm", "iiwa_joint_2", "iiwa_joint_4", 0.07, "iiwa_joint_3"),
        Capsule("forearm", "iiwa_joint_4", "iiwa_joint_6", 0.065, "iiwa_joint_5"),
        Capsule("wrist", "iiwa_joint_6", tool_frame, tool_radius, "iiwa_joint_7"),
    )


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray,
                      q2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points of segment pairs [p1, q1] and [p2, q2], each (k, 3).

    Returns (distance (k,), s (k,), t (k,)) with the closest points ``p1 + s (q1 - p1)`` and
    ``p2 + t (q2 - p2)``. Segments must have non-zero length.
    """
    return _closest(np.stack((q1 - p1, q2 - p2, p1 - p2), axis=1))


def _closest(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``segment_distances`` on ``m[k] = [d1, d2, r]`` (segment directions and start offset p1 - p2).

    Ericson, Real-Time Collision Detection, 5.1.9, vectorised with few numpy calls (at 15 pairs the cost is
    the number of calls, not the arithmetic): one batched Gram product gives all five dot products.
    """
    gram = m @ m.transpose(0, 2, 1)
    a, b, c = gram[:, 0, 0], gram[:, 0, 1], gram[:, 0, 2]
    e, f = gram[:, 1, 1], gram[:, 1, 2]
    denom = a * e - b * b
    parallel = denom <= 1e-12 * a * e
    s = np.minimum(np.maximum((b * f - c * e) / np.where(parallel, 1.0, denom), 0.0), 1.0)
    s[parallel] = 0.0
    t = (b * s + f) / e
    s = np.where(t < 0.0, np.minimum(np.maximum(-c / a, 0.0), 1.0),
                 np.where(t > 1.0, np.minimum(np.maximum((b - c) / a, 0.0), 1.0), s))
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    gap = m[:, 2] + s[:, None] * m[:, 0] - t[:, None] * m[:, 1]
    return np.sqrt((gap * gap).sum(1)), s, t


class _ArmCapsules:
    """The capsules of one arm resolved to frame ids, their endpoints as rows of one point array."""

    def __init__(self, arm: ArmKinematics, capsules: tuple[Capsule, ...]) -> None:
        self.arm = arm
        self.capsules = capsules
        m = arm.model
        frames = [m.frame_id(f) for c in capsules for f in (c.start, c.end)]
        self.frames = sorted(set(frames))
        self.start = np.array([self.frames.index(m.frame_id(c.start)) for c in capsules])
        self.end = np.array([self.frames.index(m.frame_id(c.end)) for c in capsules])
        self.carrier = [None if c.carrier is None else m.frame_id(c.carrier) for c in capsules]
        self.radius = np.array([c.radius for c in capsules])
        static = {m.frame_id(f) for c in capsules if c.carrier is None for f in (c.start, c.end)}
        m.update(np.zeros(arm.dof))  # static points do not depend on q
        self.points = np.array([m.frame_position(f) for f in self.frames])
        self._tool_row = self.frames.index(arm.tool_id) if arm.tool_id in self.frames else None
        self._moving = [(i, f) for i, f in enumerate(self.frames) if f not in static and f != arm.tool_id]
        self._data = m.data
        self._R = m.base[:3, :3].copy()
        self._p = m.base[:3, 3].copy()
        self._identity = bool(np.array_equal(self._R, np.eye(3)))
        self._jac_cache: dict[int, np.ndarray] = {}

    def update(self) -> np.ndarray:
        """The endpoint array at the arm's current q (call after the arm's model was updated)."""
        oMf = self._data.oMf
        if self._identity:
            for i, f in self._moving:
                self.points[i] = oMf[f].translation + self._p
        else:
            for i, f in self._moving:
                self.points[i] = self._R @ oMf[f].translation + self._p
        if self._tool_row is not None:
            self.points[self._tool_row] = self.arm.tool_position
        self._jac_cache.clear()
        return self.points

    def point_row(self, index: int, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """``normal . v_point`` as a row over this arm's joints (zero for a static capsule)."""
        carrier = self.carrier[index]
        if carrier is None:
            return np.zeros(self.arm.dof)
        jac = self._jac_cache.get(carrier)
        if jac is None:
            jac = self._jac_cache[carrier] = pin.getFrameJacobian(self.arm.model.model, self._data, carrier,
                                                                  pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        # Work in base axes: n_b = R' n, lever_b = R' (p - o); v_p . n = n_b' J_lin + (lever_b x n_b)' J_ang,
        # i.e. one product [n_b, lever_b x n_b] @ J (3-vector numpy calls cost more than their arithmetic)
        origin = self._data.oMf[carrier].translation
        if self._identity:
            nx, ny, nz = normal.tolist()
            lx, ly, lz = (point - self._p - origin).tolist()
        else:
            nx, ny, nz = (self._R.T @ normal).tolist()
            lx, ly, lz = (self._R.T @ (point - self._p) - origin).tolist()
        w = np.array((nx, ny, nz, ly * nz - lz * ny, lz * nx - lx * nz, lx * ny - ly * nx))
        return w @ jac


CULL_PIECES = 6


def _piece_weights(arm: _ArmCapsules, pieces: int) -> tuple[np.ndarray, np.ndarray]:
    """Interpolation weights (capsules * pieces, points) of the piece centres of each capsule, and the pieces'
    half lengths (the capsules are rigid: their lengths do not depend on q)."""
    n = len(arm.capsules)
    weights = np.zeros((n * pieces, arm.points.shape[0]))
    half = np.zeros(n * pieces)
    for c in range(n):
        length = float(np.linalg.norm(arm.points[arm.end[c]] - arm.points[arm.start[c]]))
        for i in range(pieces):
            f = (i + 0.5) / pieces
            weights[c * pieces + i, arm.start[c]] += 1.0 - f
            weights[c * pieces + i, arm.end[c]] += f
            half[c * pieces + i] = 0.5 * length / pieces
    return weights, half


class ArmDistance(Limit):
    """Keeps the surface distance of two arms' capsules >= ``min_distance``; rows for the ``count``
    closest pairs that are within ``activation`` of it (a pair further away could only be reached at an
    approach speed above ``rate * activation``)."""

    soft = True

    def __init__(self, arm_a: ArmKinematics, arm_b: ArmKinematics, capsules_a: tuple[Capsule, ...],
                 capsules_b: tuple[Capsule, ...], *, min_distance: float, rate: float, count: int = 2,
                 activation: float = np.inf) -> None:
        self.name = f"arm_distance[{arm_a.name},{arm_b.name}]"
        self.a = _ArmCapsules(arm_a, capsules_a)
        self.b = _ArmCapsules(arm_b, capsules_b)
        start = min(arm_a.columns.start, arm_b.columns.start)
        stop = max(arm_a.columns.stop, arm_b.columns.stop)
        self.columns = slice(start, stop)
        self._cols_a = slice(arm_a.columns.start - start, arm_a.columns.stop - start)
        self._cols_b = slice(arm_b.columns.start - start, arm_b.columns.stop - start)
        pairs = [(i, j) for i in range(len(capsules_a)) for j in range(len(capsules_b))
                 if capsules_a[i].carrier is not None or capsules_b[j].carrier is not None]
        self._ia = np.array([p[0] for p in pairs])
        self._ib = np.array([p[1] for p in pairs])
        self._radii = self.a.radius[self._ia] + self.b.radius[self._ib]
        # Both arms' endpoints live in one array; per pair, m = [q1 - p1, q2 - p2, p1 - p2] is one gather.
        na = self.a.points.shape[0]
        self._points = np.zeros((na + self.b.points.shape[0], 3))
        p1, q1 = self.a.start[self._ia], self.a.end[self._ia]
        p2, q2 = na + self.b.start[self._ib], na + self.b.end[self._ib]
        self._plus = np.stack((q1, q2, p1), axis=1)
        self._minus = np.stack((p1, p2, p2), axis=1)
        self._p1 = p1
        # Cull: each capsule is cut into CULL_PIECES pieces. Two pieces whose centres are further apart than
        # activation + min_distance + both radii + both half lengths cannot hold a point pair within the
        # activation distance; a capsule pair none of whose pieces are that close needs no exact distance.
        k = CULL_PIECES
        self._wa, half_a = _piece_weights(self.a, k)
        self._wb, half_b = _piece_weights(self.b, k)
        reach = (float(min_distance) + float(activation) + np.repeat(self.a.radius, k)[:, None]
                 + np.repeat(self.b.radius, k)[None, :] + half_a[:, None] + half_b[None, :])
        pair_mask = np.zeros((len(capsules_a), len(capsules_b)), dtype=bool)
        pair_mask[self._ia, self._ib] = True
        reach[~np.repeat(np.repeat(pair_mask, k, axis=0), k, axis=1)] = -1.0  # static-static: never
        self._reach2 = np.where(reach > 0, reach * reach, -1.0)
        self._pair_index = -np.ones((len(capsules_a), len(capsules_b)), dtype=np.int64)
        self._pair_index[self._ia, self._ib] = np.arange(len(pairs))
        self._cull_shape = (len(capsules_a), k, len(capsules_b), k)
        self._npairs = len(pairs)
        self.count = min(count, len(pairs))
        self.min_distance = float(min_distance)
        self.activation = float(activation)  # pairs further than min_distance + activation get no row
        self.rate = float(rate)
        self.last_distance = np.inf  # smallest surface distance at the last tick; inf: none within activation
        width = self.columns.stop - self.columns.start
        self._off = Rows(self.name, self.columns, np.full(self.count, -INACTIVE), np.full(self.count, INACTIVE),
                         soft=True, A=np.zeros((self.count, width)))  # no pair near: the same rows every time

    def _update_points(self) -> None:
        na = self.a.points.shape[0]
        self._points[:na] = self.a.update()
        self._points[na:] = self.b.update()

    def candidates(self) -> np.ndarray:
        """Indices of the pairs that may be within the activation distance (a superset; see the cull)."""
        na = self.a.points.shape[0]
        ca = self._wa @ self._points[:na]
        cb = self._wb @ self._points[na:]
        d2 = (ca * ca).sum(1)[:, None] + (cb * cb).sum(1)[None, :] - 2.0 * (ca @ cb.T)
        near = (d2 <= self._reach2).reshape(self._cull_shape).any(axis=(1, 3))
        return self._pair_index[near]

    def surface_distances(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Surface distance of every capsule pair, the closest-point parameters, and [d1, d2, r] per pair."""
        self._update_points()
        return self._exact(np.arange(self._npairs))

    def _exact(self, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        m = self._points[self._plus[pairs]] - self._points[self._minus[pairs]]
        dist, s, t = _closest(m)
        return dist - self._radii[pairs], s, t, m

    def rows(self, ctx: TickContext) -> Rows:
        self._update_points()
        candidates = self.candidates() if np.isfinite(self.activation) else np.arange(self._npairs)
        if candidates.size == 0:
            self.last_distance = np.inf  # every pair is beyond the activation distance
            return self._off
        width = self.columns.stop - self.columns.start
        A = np.zeros((self.count, width))
        lo = np.full(self.count, -INACTIVE)
        hi = np.full(self.count, INACTIVE)
        surface, s, t, m = self._exact(candidates)
        order = np.argsort(surface)[: self.count]
        self.last_distance = float(surface[order[0]])
        order = order[surface[order] - self.min_distance <= self.activation]  # the others are further still
        k = candidates[order]
        p1 = self._points[self._p1[k]]
        pa = p1 + s[order, None] * m[order, 0]
        pb = p1 - m[order, 2] + t[order, None] * m[order, 1]
        gap = pb - pa
        centre = np.sqrt((gap * gap).sum(1))
        normals = gap / np.maximum(centre, 1e-12)[:, None]
        gain = barrier_rate(self.rate, ctx.dt)
        ia, ib = self._ia[k].tolist(), self._ib[k].tolist()
        for row in range(order.shape[0]):
            if centre[row] < 1e-9:  # axes intersect: no direction to separate along, leave the row off
                continue
            A[row, self._cols_a] -= self.a.point_row(ia[row], pa[row], normals[row])
            A[row, self._cols_b] += self.b.point_row(ib[row], pb[row], normals[row])
            lo[row] = -gain * (surface[order[row]] - self.min_distance)
        return Rows(self.name, self.columns, lo, hi, soft=True, A=A)
