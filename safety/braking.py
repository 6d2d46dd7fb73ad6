"""The braking command: feasible by construction, no solver involved.

Per joint, the target is the velocity nearest to zero that the position limit allows (zero inside the limits;
a return toward the inside, at ``a dt / 2``, at or beyond them); the command moves from the previous command
toward that target by at most ``a dt`` and is then clipped to the velocity limit. So it decelerates within the
acceleration limit and never exceeds the velocity limit. Only when the previous command was already too fast
to stop in front of a limit can the position row stay violated for a few ticks (the margin covers that).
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
            target = np.clip(target, lo, np.maximum(lo, hi))
        step = self.acceleration.accel * dt
        out = np.clip(target, previous - step, previous + step)
        return np.clip(out, self.velocity.lo, self.velocity.hi)
