"""Hard per-joint limits: position (with the discrete braking bound), velocity, acceleration.

All three are box rows, so the filter can check and project them exactly.
"""

from __future__ import annotations

import numpy as np

from dpaftg_ctrl.safety.context import TickContext
from dpaftg_ctrl.safety.limits.base import Limit
from dpaftg_ctrl.safety.rows import Rows

__all__ = ["JointAccelerationLimit", "JointPositionLimit", "JointVelocityLimit", "braking_velocity"]


def braking_velocity(distance: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
    """Largest velocity toward a limit ``distance`` away that still lets the joint stop before it.

    Discrete time: a command is held for ``dt``, then the velocity can drop by ``accel * dt`` per step. The
    stopping distance after commanding v is bounded by ``v^2 / (2 a) + v dt / 2 + a dt^2 / 8`` (the
    continuous one plus the worst gap of its piecewise-linear discrete version), so the bound is the root of
    that at ``distance``: ``(-a dt + sqrt(a^2 dt^2 + 8 a (d - a dt^2 / 8))) / 2 = sqrt(2 a d) - a dt / 2``,
    with the square-root argument clamped at zero. It is negative (-a dt / 2) at and beyond the limit, and
    ``braking_velocity(d - v dt) >= v - a dt``: whatever it allowed, the next step can brake within ``accel``.
    :meth:`JointPositionLimit.bounds` raises it to 0 inside the limits (standing still is always allowed).
    """
    return np.sqrt(np.maximum(8.0 * accel * distance, 0.0)) * 0.5 - 0.5 * accel * dt


class JointPositionLimit(Limit):
    """``q_min + margin <= q <= q_max - margin``, enforced as velocity bounds that can always be braked."""

    is_box = True

    def __init__(self, robot: str, columns: slice, q_min: np.ndarray, q_max: np.ndarray, *, margin: float,
                 accel: np.ndarray) -> None:
        self.name = f"joint_position[{robot}]"
        self.robot = robot
        self.columns = columns
        self.count = columns.stop - columns.start
        self.lower = np.asarray(q_min, dtype=np.float64) + margin
        self.upper = np.asarray(q_max, dtype=np.float64) - margin
        if np.any(self.lower >= self.upper):
            raise ValueError(f"{self.name}: position margin {margin} rad leaves no joint range")
        self.accel = np.broadcast_to(np.asarray(accel, dtype=np.float64), (self.count,)).copy()
        self._2a = np.tile(2.0 * self.accel, 2)
        self._half_a = np.tile(0.5 * self.accel, 2)
        self._d = np.empty(2 * self.count)
        self._dt, self._half_a_dt = 0.0, np.zeros(2 * self.count)

    def bounds(self, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Velocity interval the position limit allows at ``q`` (also used by the braking command).

        Toward a limit ``d >= 0`` away: ``max(braking_velocity(d), 0)``. Standing still is always allowed
        inside the limits (the raw bound is negative within ``a dt^2 / 8`` of a limit: with a large ``a dt``
        that band covers the whole range and a zero command would become motion). Beyond a limit (``d < 0``) the
        bound demands a return of ``min(a dt / 2, -d / dt)``: back to the limit in one step at most, never
        faster than half a step of acceleration. Both are >= the raw bound, which only ever tightens when the
        velocity is positive: braking stays feasible (``braking_velocity(d - v dt) >= v - a dt``) and a
        positive command never carries the joint past the limit. So the interval always holds 0 inside the
        limits, and is empty only when the joint is beyond one limit and too close to the other.
        """
        # braking_velocity for both sides at once, in place: sqrt(max(2 a d, 0)) - a dt / 2
        n, d = self.count, self._d
        if dt != self._dt:
            self._dt, self._half_a_dt = dt, self._half_a * dt
        np.subtract(self.upper, q, out=d[:n])
        np.subtract(q, self.lower, out=d[n:])
        back = np.minimum(d, 0.0)
        back /= dt  # 0 inside; -(violation per step) beyond
        np.multiply(d, self._2a, out=d)
        np.maximum(d, 0.0, out=d)
        v = np.sqrt(d)
        v -= self._half_a_dt
        np.maximum(v, back, out=v)
        return -v[n:], v[:n]

    def rows(self, ctx: TickContext) -> Rows:
        lo, hi = self.bounds(ctx.arms[self.robot].q, ctx.dt)
        return Rows(self.name, self.columns, lo, hi)


class JointVelocityLimit(Limit):
    """``|qd| <= fraction * qd_max`` of the robot model."""

    is_box = True
    constant = True  # the same rows at every tick: the QP writes them once

    def __init__(self, robot: str, columns: slice, qd_max: np.ndarray, fraction: float) -> None:
        self.name = f"joint_velocity[{robot}]"
        self.columns = columns
        self.count = columns.stop - columns.start
        self.hi = np.asarray(qd_max, dtype=np.float64) * fraction
        self.lo = -self.hi

    def rows(self, ctx: TickContext) -> Rows:
        return Rows(self.name, self.columns, self.lo, self.hi)


class JointAccelerationLimit(Limit):
    """``|qd - qd_prev| <= accel * dt`` relative to the previous filtered command.

    Intersected after the position and velocity rows (``yields_to_position``): when encoder noise moves q a
    little past the point the previous command was braking for, the position row wins by a small margin.
    """

    is_box = True
    yields_to_position = True

    def __init__(self, robot: str, columns: slice, accel: np.ndarray) -> None:
        self.name = f"joint_acceleration[{robot}]"
        self.columns = columns
        self.count = columns.stop - columns.start
        self.accel = np.broadcast_to(np.asarray(accel, dtype=np.float64), (self.count,)).copy()

    def rows(self, ctx: TickContext) -> Rows:
        prev = ctx.qd_prev[self.columns]
        step = self.accel * ctx.dt
        return Rows(self.name, self.columns, prev - step, prev + step)
