"""Minimum distance between two arms, as capsules, linearised into braking-aware soft barrier rows.

Each arm is a chain of capsules between points of its model (a static shoulder from the base to joint 2,
upper arm joint 2 -> 4, forearm 4 -> 6, wrist and tool 6 -> tool point). The point at parameter s of a
segment [P0, P1] moves at ``(1 - s) J0 qd + s J1 qd`` (J0, J1 the endpoints' linear Jacobians). Every capsule
pair gets two rows (vectorised over the pairs): at its closest points, and at the other end of their overlap
(for nearly parallel capsules the closest points can jump there within a tick). Each row is

    A qd = n . (v_b - v_a) >= -bound(h),    bound(h) = min(g h, braking_velocity(h, a_row, dt)),
    a_row = share * sum_j |A_j| a_j,

n the unit vector from a's point to b's, ``h = |p_b - p_a| - r_a - r_b - min_distance`` the gap, ``A qd`` the
rate at which it changes, g the discrete barrier gain of ``distance_rate``. The bound is the first-order
barrier and, as for the joint positions, the discrete braking bound applied to the gap: ``sum_j |A_j| a_j``
is the most the acceleration rows let the approach rate change per second, so an approach the row allowed can
still be stopped before ``min_distance`` with ``share`` of it. A row is on whenever the acceleration box lets
its gap close faster than its bound this tick, whichever pairs are nearest (before, only the
``distance_rows`` nearest pairs had rows); otherwise it cannot bind and is left off. The row count never
changes: the QP's sparsity pattern is fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from dpaftg_ctrl.safety.context import ArmKinematics, TickContext
from dpaftg_ctrl.safety.limits.base import Limit, barrier_rate
from dpaftg_ctrl.safety.limits.joint import braking_velocity
from dpaftg_ctrl.safety.rows import INACTIVE, Rows

__all__ = ["ArmDistance", "Capsule", "iiwa_capsules", "pair_distances", "segment_distances"]


@dataclass(frozen=True)
class Capsule:
    """Segment between the origins of two model frames, inflated by ``radius``; ``carrier`` is the joint frame
    whose motion the whole segment follows (None: the segment is fixed in the base, and a pair of two fixed
    capsules gets no rows)."""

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
    dist, s, t, _ = _closest(np.stack((q1 - p1, q2 - p2, p1 - p2), axis=1))
    return dist, s, t


def pair_distances(m: np.ndarray) -> np.ndarray:
    """``segment_distances``' distances from ``m[k] = [q1 - p1, q2 - p2, p1 - p2]`` (one gather per pair)."""
    return _closest(m)[0]


def _closest(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``segment_distances`` on ``m[k] = [d1, d2, r]`` (segment directions and start offset p1 - p2), and the
    vector between the closest points (from the second segment's to the first's).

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
    return np.sqrt((gap * gap).sum(1)), s, t, gap


# the ufuncs' reductions directly (ndarray.sum / .min / np.all add a Python layer: a third of their cost here)
_add, _min, _max, _all = np.add.reduce, np.minimum.reduce, np.maximum.reduce, np.logical_and.reduce

OTHER_END = 0.02  # m: the other end of an overlap gets its own row when this far from the closest points


_COEF = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, -1.0, 0.0]])  # of (b, c, f)


class PointPairs:
    """Candidate point pairs of ``k`` segment pairs (``m[k] = [d1, d2, r]``: directions and start offset
    p1 - p2); a workspace reused tick after tick (``compute``).

    The segment distance is the minimum of a convex quadratic over the (s, t) square: at its stationary
    point, or on one of the square's four edges, the "end" candidates (an end of one segment and its nearest
    point on the other); the closest points are the best of those five. For nearly parallel capsules the
    distance varies almost linearly along their overlap and the minimiser sits at one end of it; a small
    rotation moves it to the other end within a tick, and the gap's rate there can be several times the rate
    at the closest points (seen: 0.07 m/s at the closest points, 0.56 m/s at the other end, on the lab
    cell's wrists). The overlap's ends are, on each side, the nearer of that side's two end candidates (a's
    start with b's start, or with b's end where the segments point opposite ways); :meth:`other_end` is the
    side further from the closest points. Vectorised with few numpy calls (at 15 pairs the cost is the number
    of calls, not the arithmetic).
    """

    def __init__(self, k: int) -> None:
        self.cols = np.arange(k)
        self._st = np.empty((2, 5, k))  # s, t of: a's start -> b, a's end -> b, b's start -> a, b's end -> a,
        self.s, self.t = self._st  # and the stationary point
        self.s[0], self.s[1], self.t[2], self.t[3] = 0.0, 1.0, 0.0, 1.0
        self._w = np.ones((5, k, 1, 3))  # [s, -t, 1] per candidate: gap = s d1 - t d2 + r

    def compute(self, m: np.ndarray) -> PointPairs:
        """The candidates of ``m`` (k segment pairs); returns itself."""
        g = (m @ m.transpose(0, 2, 1)).reshape(-1, 9)
        a, b, c, e, f = g[:, 0], g[:, 1], g[:, 2], g[:, 4], g[:, 5]
        s, t, st = self.s, self.t, self._st
        # t0, t1, s2, s3 (unclipped; a zero-length segment gives 0, not NaN)
        ratio = (_COEF @ g[:, (1, 2, 5)].T) / np.maximum(g[:, (4, 4, 0, 0)].T, 1e-300)
        t[:2], s[2:4] = ratio[:2], ratio[2:]
        denom = np.maximum(a * e - b * b, 1e-300)  # (nearly) parallel: a huge stationary point, clipped below
        s[4], t[4] = (b * f - c * e) / denom, (a * f - b * c) / denom
        np.minimum(np.maximum(st, 0.0, out=st), 1.0, out=st)
        w = self._w
        w[:, :, 0, 0] = s
        np.negative(t, out=w[:, :, 0, 1])
        self.gap = (w @ m)[:, :, 0]  # a's point less b's
        self.dist2 = _add(np.square(self.gap), -1)
        self.best = np.argmin(self.dist2, axis=0)
        self.closest = np.sqrt(self.dist2[self.best, self.cols])  # the segment distances
        self._b, self._la, self._lb = b, a, e
        return self

    def other_end(self, apart: float = OTHER_END) -> tuple[np.ndarray, np.ndarray]:
        """Per pair, the candidate at the other end of the overlap, and whether it is at least ``apart`` (m,
        summed over both segments) from the closest points."""
        cols, dist2, s, t = self.cols, self.dist2, self.s, self.t
        side_a = np.where(self._b >= 0.0, 2, 3)  # segments pointing the same way: a's start faces b's start
        first = np.where(dist2[0] <= dist2[side_a, cols], 0, side_a)
        second = np.where(dist2[1] <= dist2[5 - side_a, cols], 1, 5 - side_a)
        far = np.abs(s - s[self.best, cols]) * np.sqrt(self._la) + np.abs(t - t[self.best, cols]) * np.sqrt(self._lb)
        far1, far2 = far[first, cols], far[second, cols]
        return np.where(far2 >= far1, second, first), np.maximum(far1, far2) >= apart

    def select(self, pick: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """s, t, gap vectors and distances of the candidates ``pick`` ((r, k) candidate indices)."""
        cols = self.cols
        return self.s[pick, cols], self.t[pick, cols], self.gap[pick, cols], np.sqrt(self.dist2[pick, cols])


def closest_and_other_end(m: np.ndarray, apart: float = OTHER_END) -> tuple[np.ndarray, ...]:
    """Per segment pair, [0] the closest points and [1] the other end of their overlap (``PointPairs``):
    s and t (2, k), the vectors between the points (a's less b's, (2, k, 3)), their lengths (2, k), and a mask
    (k,) of the pairs whose other end is at least ``apart`` from the closest points."""
    pp = PointPairs(m.shape[0]).compute(m)
    other, apart_mask = pp.other_end(apart)
    return (*pp.select(np.stack((pp.best, other))), apart_mask)


class _ArmCapsules:
    """The capsules of one arm resolved to frame ids; it writes its endpoints, and their linear Jacobians
    (world axes, zero for the static ones) into its rows of arrays shared with the other arm."""

    def __init__(self, arm: ArmKinematics, capsules: tuple[Capsule, ...]) -> None:
        self.arm = arm
        self.capsules = capsules
        m = arm.model
        frames = [m.frame_id(f) for c in capsules for f in (c.start, c.end)]
        self.frames = sorted(set(frames))
        self.start = np.array([self.frames.index(m.frame_id(c.start)) for c in capsules])
        self.end = np.array([self.frames.index(m.frame_id(c.end)) for c in capsules])
        self.radius = np.array([c.radius for c in capsules])
        static = {m.frame_id(f) for c in capsules if c.carrier is None for f in (c.start, c.end)}
        m.update(np.zeros(arm.dof))  # static points do not depend on q
        self.points = np.array([m.frame_position(f) for f in self.frames])
        self.jacobians = np.zeros((len(self.frames), 3, arm.dof))
        self._tool_row = self.frames.index(arm.tool_id) if arm.tool_id in self.frames else None
        self._moving = [(i, f) for i, f in enumerate(self.frames) if f not in static and f != arm.tool_id]
        self._data = m.data
        self._R = m.base[:3, :3].copy()
        self._p = m.base[:3, 3].copy()
        self._identity = bool(np.array_equal(self._R, np.eye(3)))

    def share(self, points: np.ndarray, jacobians: np.ndarray) -> None:
        """Write into these views from now on (the arm's rows of the pair's arrays), starting from its own."""
        points[:] = self.points
        jacobians[:] = self.jacobians
        self.points, self.jacobians = points, jacobians

    def update(self) -> None:
        """Endpoints and their Jacobians at the arm's current q (call after the arm's model was updated)."""
        oMf, data, model = self._data.oMf, self._data, self.arm.model.model
        points, jac = self.points, self.jacobians
        world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        if self._identity:
            for i, f in self._moving:
                points[i] = oMf[f].translation + self._p
                jac[i] = pin.getFrameJacobian(model, data, f, world)[:3]
        else:
            for i, f in self._moving:
                points[i] = self._R @ oMf[f].translation + self._p
                jac[i] = self._R @ pin.getFrameJacobian(model, data, f, world)[:3]
        if self._tool_row is not None:
            points[self._tool_row] = self.arm.tool_position
            jac[self._tool_row] = self.arm.tool_jacobian[:3]


class ArmDistance(Limit):
    """Keeps the surface distance of two arms' capsules >= ``min_distance``: two braking-aware rows per
    capsule pair (its closest points and the other end of their overlap; see the module docstring), each on
    whenever it can close faster than its braking bound allows within this tick.

    ``accel`` is each arm's joint acceleration limit (rad/s^2), ``relax`` the share of ``accel * dt`` by which
    the acceleration rows may yield to the position rows (so a command moves by at most ``accel * dt * (1 +
    relax)`` per tick), ``share`` the part of the acceleration box's deceleration the braking bound counts on (the
    rest is left for the change of the geometry within a tick and for the other rows).
    """

    soft = True
    sparse_slots = 8  # rows on at once, mostly 0-2 (up to 10 seen with the arms placed through each other)

    def __init__(self, arm_a: ArmKinematics, arm_b: ArmKinematics, capsules_a: tuple[Capsule, ...],
                 capsules_b: tuple[Capsule, ...], *, min_distance: float, rate: float,
                 accel: tuple[np.ndarray, np.ndarray], share: float = 0.5, relax: float = 0.0) -> None:
        self.name = f"arm_distance[{arm_a.name},{arm_b.name}]"
        self.a = _ArmCapsules(arm_a, capsules_a)
        self.b = _ArmCapsules(arm_b, capsules_b)
        start = min(arm_a.columns.start, arm_b.columns.start)
        stop = max(arm_a.columns.stop, arm_b.columns.stop)
        self.columns = slice(start, stop)
        width = stop - start
        self._cols_a = slice(arm_a.columns.start - start, arm_a.columns.stop - start)
        self._cols_b = slice(arm_b.columns.start - start, arm_b.columns.stop - start)
        pairs = [(i, j) for i in range(len(capsules_a)) for j in range(len(capsules_b))
                 if capsules_a[i].carrier is not None or capsules_b[j].carrier is not None]
        self._ia = np.array([p[0] for p in pairs])
        self._ib = np.array([p[1] for p in pairs])
        self._radii = self.a.radius[self._ia] + self.b.radius[self._ib]
        # Both arms' endpoints (and their Jacobians, over this limit's columns) live in one array each; per
        # pair, m = [q1 - p1, q2 - p2, p1 - p2] is one gather.
        na, nb = self.a.points.shape[0], self.b.points.shape[0]
        self._points = np.zeros((na + nb, 3))
        self._jac = np.zeros((na + nb, 3, width))
        self.a.share(self._points[:na], self._jac[:na, :, self._cols_a])
        self.b.share(self._points[na:], self._jac[na:, :, self._cols_b])
        p1, q1 = self.a.start[self._ia], self.a.end[self._ia]
        p2, q2 = na + self.b.start[self._ib], na + self.b.end[self._ib]
        self._plus = np.stack((q1, q2, p1), axis=1)
        self._minus = np.stack((p1, p2, p2), axis=1)
        self._ends = np.stack((p1, q1, p2, q2))  # (4, pairs): each pair's endpoints
        self._npairs = n = len(pairs)
        self._pairs = PointPairs(n)
        self._coef = np.empty((2 * n, 4, 1))  # per row: the weights of its pair's four endpoints
        self.count = 2 * n  # rows [0, n): each pair's closest points; [n, 2n): the other end of its overlap
        self._radii2 = np.tile(self._radii, 2)
        self._ends2 = np.tile(self._ends, 2).T  # (rows, 4)
        self._hi = np.full(self.count, INACTIVE)
        self._off = Rows(self.name, self.columns, np.full(self.count, -INACTIVE), self._hi, soft=True,
                         A=np.zeros((self.count, width)))  # every row off: the same rows every time
        self.min_distance = float(min_distance)
        self.rate = float(rate)
        self.share = float(share)
        self.accel = np.zeros(width)  # per column of this limit (both arms), rad/s^2
        self.accel[self._cols_a] = np.broadcast_to(np.asarray(accel[0], dtype=np.float64), (arm_a.dof,))
        self.accel[self._cols_b] = np.broadcast_to(np.asarray(accel[1], dtype=np.float64), (arm_b.dof,))
        self.relax = float(relax)
        self._own = np.r_[np.arange(width)[self._cols_a], np.arange(width)[self._cols_b]]
        self.last_distance = np.inf  # smallest surface distance at the last tick (inf: not computed)
        self.last_gaps = np.full(self.count, np.inf)  # per row: its points' surface distance less min_distance
        self._dt, self._gain, self._step = 0.0, 0.0, np.zeros(width)

    @property
    def pairs(self) -> list[tuple[str, str]]:
        """The capsule pair of each row (the same for row k and row k + count / 2)."""
        names = [(self.a.capsules[i].name, self.b.capsules[j].name) for i, j in zip(self._ia, self._ib, strict=True)]
        return names + names

    def surface_distances(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Surface distance of every capsule pair, the closest-point parameters, and [d1, d2, r] per pair."""
        self._update_points()
        m = self._points[self._plus] - self._points[self._minus]
        dist, s, t, _ = _closest(m)
        return dist - self._radii, s, t, m

    def _update_points(self) -> None:
        self.a.update()
        self.b.update()

    def bound(self, gap: np.ndarray, decel: np.ndarray, dt: float) -> np.ndarray:
        """Approach rate (m/s) allowed at surface gaps ``gap`` (beyond ``min_distance``) of rows that can be
        decelerated at ``decel`` (m/s^2): ``min(g h, braking_velocity(h))``, at least 0 inside (standing
        still is always allowed), and the barrier's return ``g h < 0`` beyond."""
        if dt != self._dt:
            self._dt, self._gain, self._step = dt, barrier_rate(self.rate, dt), self.accel * dt * (1.0 + self.relax)
        inside = np.maximum(np.minimum(self._gain * gap, braking_velocity(gap, decel, dt)), 0.0)
        return np.where(gap >= 0.0, inside, self._gain * gap)

    def _speeds(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, float]:
        """Per pair: R, the most its two capsules' points can move apart or together this tick (each joint's
        command changed by up to ``step`` from the previous one; the speed and ``sum_j |dv/dqd_j| step_j``
        are convex along a segment, so their maxima are at its ends), D, the most ``share * sum_j |A_j| a_j``
        of a row of the pair can be, and T = tau / share, tau the time in which every joint can stop."""
        qd = ctx.qd_prev[self.columns]
        jac = self._jac
        v = jac @ qd
        col = np.sqrt(_add(np.square(jac), 1))  # (endpoints, joints): |dv/dqd_j|
        e = (np.sqrt(_add(np.square(v), 1)) + col @ self._step)[self._ends]
        reach = np.maximum(e[0], e[1]) + np.maximum(e[2], e[3])
        e = (col @ self.accel)[self._ends]
        decel = self.share * (np.maximum(e[0], e[1]) + np.maximum(e[2], e[3]))
        own = self._own  # the two arms' joints (a third arm's columns may lie between them)
        return reach, decel, float(_max((np.abs(qd[own]) + self._step[own]) / self.accel[own])) / self.share

    def _all_off(self, h: np.ndarray, speeds: tuple[np.ndarray, np.ndarray, float]) -> bool:
        """Whether no row can bind this tick, from bounds that need no rows (sound: where it says so, every
        row is off anyway): ``h`` at most each pair's (closest points') gap, the least of its rows'; its
        approach rate this tick at most R and at most ``T a_row``, ``a_row <= D`` its row's braking
        deceleration (``_speeds``). A row is off when ``g h >= R`` and ``braking_velocity(h, a_row) >=
        min(R, T a_row)`` for every ``a_row <= D``: for ``a_row <= R / T`` that holds when
        ``h >= R (T + dt / 2)^2 / (2 T)``, and above, the bound being concave in ``a_row``, when it also holds
        at ``a_row = D``."""
        reach, decel, T = speeds
        if _min(h) <= 0.0 or _min(self._gain * h - reach) < 0.0:
            return False
        if _min(2.0 * T * h - reach * (T + 0.5 * self._dt) ** 2) < 0.0:
            return False
        return bool(_all((braking_velocity(h, decel, self._dt) >= reach) | (decel * T <= reach)))

    def rows(self, ctx: TickContext) -> Rows:
        if ctx.dt != self._dt:
            self.bound(np.zeros(1), np.ones(1), ctx.dt)  # the gain and step of this period
        self._update_points()
        # First the pairs' bounding spheres (a capsule within a sphere around its middle), then, if they do
        # not settle it, the exact closest points: where no row can bind, every row is off.
        p = self._points
        a0, a1, b0, b1 = p[self._ends[0]], p[self._ends[1]], p[self._ends[2]], p[self._ends[3]]
        mid, ha, hb = a0 + a1 - b0 - b1, a1 - a0, b1 - b0
        spheres = 0.5 * (np.sqrt(_add(np.square(mid), 1)) - np.sqrt(_add(np.square(ha), 1))
                         - np.sqrt(_add(np.square(hb), 1))) - self._radii - self.min_distance
        speeds = self._speeds(ctx)
        n = self._npairs
        if self._all_off(spheres, speeds):
            self.last_distance, self.last_gaps = np.inf, np.full(self.count, np.inf)  # not computed
            return self._off
        pp = self._pairs.compute(self._points[self._plus] - self._points[self._minus])
        closest = pp.closest - self._radii - self.min_distance
        self.last_distance = float(_min(closest)) + self.min_distance
        if self._all_off(closest, speeds):
            self.last_gaps = np.concatenate((closest, np.full(n, np.inf)))
            return self._off
        pick, other = pp.other_end()
        # rows [0, n): each pair's closest points; [n, 2n): the other end of its overlap
        s, t, gap, centre = pp.select(np.stack((pp.best, pick)))
        s, t, gap, centre = s.reshape(-1), t.reshape(-1), gap.reshape(-1, 3), centre.reshape(-1)  # gap: a's less b's
        h = centre - self._radii2 - self.min_distance
        self.last_gaps = h
        # A_k = n_k . (v_b - v_a): the point at s of [P0, P1] moves at (1 - s) J0 qd + s J1 qd (exact for fixed s)
        normals = gap / -np.maximum(centre, 1e-12)[:, None]  # from a's point to b's
        coef = self._coef[:, :, 0]  # the endpoints' weights: a's start, a's end, b's start, b's end
        np.subtract(s, 1.0, out=coef[:, 0])
        np.negative(s, out=coef[:, 1])
        np.subtract(1.0, t, out=coef[:, 2])
        coef[:, 3] = t
        w = (self._coef * normals[:, None, :]).reshape(-1, 1, 12)  # (rows, 1, 4 ends x 3)
        A = (w @ self._jac[self._ends2].reshape(self.count, 12, -1))[:, 0]
        absA = np.abs(A)
        lo = -self.bound(h, self.share * (absA @ self.accel), ctx.dt)
        # Off: rows the acceleration box already keeps (their gap cannot close faster than allowed within one
        # step of the previous command), points whose capsule axes meet (no direction to separate along),
        # and the other end where it is (almost) the closest points.
        off = (A @ ctx.qd_prev[self.columns] - absA @ self._step >= lo) | (centre < 1e-9)
        off[n:] |= ~other
        A[off] = 0.0
        lo[off] = -INACTIVE
        return Rows(self.name, self.columns, lo, self._hi, soft=True, A=A)
