"""The braking command: it brakes by construction, for any configuration and any state, no solver involved.

Per joint, the target is zero inside the position limits; beyond a limit it is the position row's return
(toward the inside, at most ``a dt / 2``, and no further than back to the limit in one step); where the rows
conflict (beyond one limit and too close to the other) it is zero. The command moves from the previous command
toward that target by at most ``a dt`` and is then clipped to the velocity limit. So per joint it either keeps
the previous command's sign and is no faster (it decelerates), or it is the return from a violated limit, no
faster than that return; from rest inside the limits it stays at rest. It never turns toward a limit and never
exceeds the velocity limit. Only a previous command already too fast to stop in front of a limit can keep the
position row violated for a few ticks (the margin covers that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpaftg_ctrl.safety.limits.joint import JointAccelerationLimit, JointPositionLimit, JointVelocityLimit

__all__ = ["ArmBrake"]


@dataclass(frozen=True)
class ArmBrake:
    position: JointPositionLimit
    velocity: JointVelocityLimit
    acceleration: JointAccelerationLimit

    def command(self, q: np.ndarray | None, previous: np.ndarray, dt: float) -> np.ndarray:
        """Braking velocities for one arm; ``q`` None (unknown) means: just decelerate to zero."""
        target = np.zeros_like(previous)
        if q is not None:
            lo, hi = self.position.bounds(q, dt)
            # inside the limits lo <= 0 <= hi and the target stays 0; beyond one, the return (hi < 0 beyond the
            # upper limit, lo > 0 beyond the lower); an empty interval (lo > hi) gives no safe direction: stop
            target = np.where(lo <= hi, np.clip(target, lo, hi), 0.0)
        step = self.acceleration.accel * dt
        out = np.clip(target, previous - step, previous + step)
        return np.clip(out, self.velocity.lo, self.velocity.hi)
