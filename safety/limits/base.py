"""The interface every limit implements: a fixed shape, then rows per tick."""

from __future__ import annotations

import abc

import numpy as np

from dpaftg_ctrl.safety.context import TickContext
from dpaftg_ctrl.safety.rows import Rows

__all__ = ["Limit", "barrier_rate"]


def barrier_rate(rate: float, dt: float) -> float:
    """Per-second gain of a discrete barrier ``h_next >= exp(-rate dt) h``: ``(1 - exp(-rate dt)) / dt``.

    It tends to ``rate`` as dt -> 0 and never exceeds 1/dt, so a rate given in 1/s behaves the same at 60 Hz
    and at 1 kHz and can never overshoot the boundary in one step.
    """
    return float(-np.expm1(-rate * dt) / dt)


class Limit(abc.ABC):
    """A constraint on the joint-velocity command. Subclasses set ``name``, ``columns``, ``count``, ``soft``
    and ``is_box`` at construction and never change them (the QP's sparsity pattern depends on them).

    Two flags of box limits tell the QP how to stack them (docs/adding-a-limit.md): ``constant`` -- the rows
    are the same at every tick and do not read the tick's context (``rows(None)`` is valid), so the QP writes
    them once; ``yields_to_position`` -- the box is intersected after the position and velocity boxes and gives
    way where they leave it no room (the acceleration limit)."""

    name: str
    columns: slice
    count: int
    soft: bool = False
    is_box: bool = False
    constant: bool = False
    yields_to_position: bool = False
    # General rows only: at most this many of the rows are usually on at once (the others have both bounds
    # at +-INACTIVE); the QP then solves a compact problem with that many of them, the full one on ticks with
    # more on (exact either way: qp.CompactingBackend). None: every row is kept.
    sparse_slots: int | None = None

    @abc.abstractmethod
    def rows(self, ctx: TickContext) -> Rows:
        """This tick's rows. Called once per tick, after the arms' kinematics were updated."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any internal state (filters); called by ``SafetyFilter.reset``."""
