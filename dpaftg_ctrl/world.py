"""What a simulated world offers the runtime besides its devices: one typed hook object per cell.

A simulated world (``drivers/sim``) hands its :class:`WorldHooks` to the cell's device context when it is
built (``DeviceContext.offer_world``); the runtime reads them only through :class:`~dpaftg_ctrl.cell.Cell`
(``stepper``, ``reset_world``, ``task_context``, ``hidden_parameters``, ``task_signals``). On hardware there
is none, and those accessors say so: no stepper, nothing to reset, an empty task context.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

__all__ = ["Stepper", "TaskSignalsView", "WorldHooks"]


class Stepper(Protocol):
    """Steps the simulated world (and the cell's simulated clock) by one control period."""

    def advance(self, dt: float) -> None: ...


class TaskSignalsView(Protocol):
    """The world's task signals after the last step, as the metrics and the Gymnasium reward read them."""

    t: float
    force_peak_vec: np.ndarray  # the tick's peak chisel contact force (world frame, N)
    chisel_on_sheet: bool
    released: int  # bonds released so far
    bond_count: int
    separated: bool  # the episode's goal
    events: Sequence[Mapping[str, Any]]  # time-stamped task events (bond releases, slips, ...)


@dataclass(frozen=True)
class WorldHooks:
    """The simulated world's side of the runtime: stepping, episode reset and what the task shows.

    ``task_context``: what a human demonstrator knows of the task (the workpiece, its placement), offered to
    policies that ask for it; ``task_hidden``: hidden parameters (bond strengths) for the episode record only,
    never for policies; ``task_signals``: the current :class:`TaskSignalsView`.
    """

    stepper: Stepper
    reset: Callable[[int], None]
    task_context: Callable[[], Mapping[str, Any]]
    task_hidden: Callable[[], Mapping[str, Any]]
    task_signals: Callable[[], TaskSignalsView]
