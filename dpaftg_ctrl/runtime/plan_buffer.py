"""The plan buffer between the slow and the fast loop: atomic, versioned, time-stamped (zero-order hold).

The writer (planner thread, bus subscriber or the lockstep scheduler) publishes whole :class:`PlanSlot`
objects; a reader gets the newest slot in one reference read, never a half-written plan, and never waits
for the planner.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from dpaftg_ctrl.policy import Plan

__all__ = ["PlanBuffer", "PlanSlot"]


@dataclass(frozen=True, slots=True)
class PlanSlot:
    """One published plan. ``plan.stamp`` is its observation time, ``visible_t`` when the fast loop got it.

    ``latency`` is the planner latency that was used (measured wall time or the configured figure).
    """

    plan: Plan
    version: int
    visible_t: float
    latency: float

    @property
    def obs_t(self) -> float:
        return self.plan.stamp

    def age(self, now: float) -> float:
        """Age of the plan's observation at ``now`` (what the plan timeout compares)."""
        return now - self.plan.stamp

    @property
    def skill(self) -> int:
        skill = self.plan.info.get("skill", -1) if self.plan.info else -1
        try:
            return int(skill)
        except (TypeError, ValueError):
            return -1


class PlanBuffer:
    """Single-slot mailbox of the newest plan. Versions count up from 1; a stale publish is refused."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._slot: PlanSlot | None = None
        self._version = 0

    def publish(self, plan: Plan, visible_t: float, latency: float) -> PlanSlot | None:
        """Make ``plan`` the current one, unless a plan from a newer observation is already there."""
        with self._lock:
            if self._slot is not None and plan.stamp < self._slot.plan.stamp:
                return None
            self._version += 1
            slot = PlanSlot(plan, self._version, float(visible_t), float(latency))
            self._slot = slot
            return slot

    def latest(self) -> PlanSlot | None:
        return self._slot  # a single reference read is atomic; slots are immutable

    @property
    def version(self) -> int:
        return self._version

    def clear(self) -> None:
        with self._lock:
            self._slot = None
