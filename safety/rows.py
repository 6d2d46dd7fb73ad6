"""Constraint rows as the limits hand them to the QP, and the layout of the decision vector.

The decision vector is ``x = [qd_robot_0, qd_robot_1, ...]`` (robots in cell order). A limit contributes
either *box rows* (a per-joint interval ``lo <= x[columns] <= hi``: hard, exactly checkable, exactly
projectable by clipping) or *general rows* (``lo <= A x[columns] <= hi``, usually soft: the QP adds one
penalised slack variable per soft row). Every limit returns the same row count with the same column span at
every tick, so that the QP's sparsity pattern never changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["INACTIVE", "Rows", "VariableLayout"]

INACTIVE = 1.0e20  # bound of a row that does not constrain at this tick (kept, so that the pattern is fixed)


@dataclass(slots=True)
class Rows:
    """Rows of one limit for one tick.

    ``A`` is None for box rows (identity over ``columns``), else a (k, width of columns) matrix.
    ``lo`` and ``hi`` are (k,) vectors; a row that is off this tick has bounds -INACTIVE / +INACTIVE.
    """

    name: str
    columns: slice
    lo: np.ndarray
    hi: np.ndarray
    soft: bool = False
    A: np.ndarray | None = None

    @property
    def is_box(self) -> bool:
        return self.A is None

    @property
    def count(self) -> int:
        return int(self.lo.shape[0])


@dataclass(frozen=True)
class VariableLayout:
    """Where each robot's joint velocities sit in the decision vector."""

    robot_names: tuple[str, ...]
    dofs: tuple[int, ...]

    @property
    def size(self) -> int:
        return int(sum(self.dofs))

    def columns(self, robot: str) -> slice:
        start = 0
        for name, n in zip(self.robot_names, self.dofs, strict=True):
            if name == robot:
                return slice(start, start + n)
            start += n
        raise KeyError(f"no robot named '{robot}' (robots: {list(self.robot_names)})")

    def split(self, x: np.ndarray) -> dict[str, np.ndarray]:
        return {name: x[self.columns(name)].copy() for name in self.robot_names}

    def join(self, per_robot: dict[str, np.ndarray] | None, default: float = 0.0) -> np.ndarray:
        out = np.full(self.size, default)
        if per_robot:
            for name in self.robot_names:
                if name in per_robot:
                    out[self.columns(name)] = per_robot[name]
        return out
