"""Stacks the limits' rows into one QP with a fixed structure and hands it to a backend.

    minimise  sum_j w_j (qd_j - qd_nominal_j)^2 + rho sum_i s_i^2
    subject to  lb <= qd <= ub                     (intersection of all box rows: hard)
                gl <= A qd - s <= gu               (general rows; s_i = 0 fixed for hard general rows)

One free slack per soft row, penalised by ``rho`` (``safety.slack_penalty``): the soft rows (workspace,
contact force, arm distance) may give way when they conflict with the hard boxes, never the boxes. The
solver sees the slack scaled, ``s = s' / sqrt(rho)`` (unit Hessian, coefficient ``-1/sqrt(rho)``): the same
problem, better conditioned for first-order solvers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from dpaftg_ctrl.safety.backends import QPBackend, QPData, SolveOutcome
from dpaftg_ctrl.safety.context import TickContext
from dpaftg_ctrl.safety.limits.base import Limit

__all__ = ["Assembled", "SafetyQP"]


@dataclass(slots=True)
class Assembled:
    """One tick's problem over the joint velocities (slack columns excluded)."""

    lb: np.ndarray
    ub: np.ndarray
    G: np.ndarray
    gl: np.ndarray
    gu: np.ndarray
    box_lo: np.ndarray  # every box row stacked (before intersecting), for the active set
    box_hi: np.ndarray

    def box_gap(self) -> float:
        """Largest ``lb - ub``: > 0 means the hard box is empty (infeasible)."""
        return float(np.max(self.lb - self.ub))

    def close_rounding_gaps(self) -> None:
        """Make intervals with lb slightly above ub (rounding) the single point between them."""
        bad = self.lb > self.ub
        mid = 0.5 * (self.lb[bad] + self.ub[bad])
        self.lb[bad] = mid
        self.ub[bad] = mid

    def finite(self) -> bool:
        """No NaN anywhere (infinite bounds are fine: they mean "no bound")."""
        return not (np.isnan(self.lb).any() or np.isnan(self.ub).any() or np.isnan(self.G).any()
                    or np.isnan(self.gl).any() or np.isnan(self.gu).any())


class SafetyQP:
    def __init__(self, size: int, limits: Sequence[Limit], weights: np.ndarray, slack_penalty: float,
                 backend: QPBackend) -> None:
        self.size = size
        self.limits = list(limits)
        self.box_limits = [lim for lim in self.limits if lim.is_box]
        self.general_limits = [lim for lim in self.limits if not lim.is_box]
        for lim in self.box_limits:
            if lim.soft:
                raise ValueError(f"{lim.name}: box rows are always hard")
        self.offsets: list[int] = []
        m = 0
        for lim in self.general_limits:
            self.offsets.append(m)
            m += lim.count
        self.m = m
        soft_rows = [self.offsets[i] + k for i, lim in enumerate(self.general_limits) if lim.soft
                     for k in range(lim.count)]
        self.soft_rows = np.array(soft_rows, dtype=np.int64)
        n_slack = len(soft_rows)
        self.weights = np.asarray(weights, dtype=np.float64)
        mask = np.zeros((m, size + n_slack), dtype=bool)
        for i, lim in enumerate(self.general_limits):
            mask[self.offsets[i]: self.offsets[i] + lim.count, lim.columns] = True
        mask[self.soft_rows, size + np.arange(n_slack)] = True
        self._G_full = np.zeros(mask.shape)
        self._G_full[self.soft_rows, size + np.arange(n_slack)] = -1.0 / np.sqrt(float(slack_penalty))
        self._G = self._G_full[:, :size]  # a view: assembling writes straight into the backend's matrix
        self._c = np.zeros(size + n_slack)
        self._lb = np.full(size + n_slack, -np.inf)
        self._ub = np.full(size + n_slack, np.inf)
        # Every box row, stacked, with the column it bounds and the limit it belongs to (for the active set).
        self._box_offsets = np.cumsum([0] + [lim.count for lim in self.box_limits])
        self._box_cols = np.concatenate([np.arange(lim.columns.start, lim.columns.stop)
                                         for lim in self.box_limits]) if self.box_limits else np.zeros(0, int)
        self._box_owner = np.repeat(np.arange(len(self.box_limits)), [lim.count for lim in self.box_limits])
        self._general_owner = np.repeat(np.arange(len(self.general_limits)),
                                        [lim.count for lim in self.general_limits])
        self.backend = backend
        backend.setup(np.concatenate([self.weights, np.ones(n_slack)]), mask)

    def assemble(self, ctx: TickContext) -> Assembled:
        nb = int(self._box_offsets[-1])
        box_lo = np.empty(nb)
        box_hi = np.empty(nb)
        for lim, off in zip(self.box_limits, self._box_offsets, strict=False):
            r = lim.rows(ctx)
            box_lo[off:off + lim.count] = r.lo
            box_hi[off:off + lim.count] = r.hi
        lb = np.full(self.size, -np.inf)
        ub = np.full(self.size, np.inf)
        np.maximum.at(lb, self._box_cols, box_lo)
        np.minimum.at(ub, self._box_cols, box_hi)
        gl = np.empty(self.m)
        gu = np.empty(self.m)
        G = self._G
        for lim, off in zip(self.general_limits, self.offsets, strict=True):
            r = lim.rows(ctx)
            end = off + lim.count
            G[off:end, r.columns] = r.A
            gl[off:end] = r.lo
            gu[off:end] = r.hi
        return Assembled(lb, ub, G, gl, gu, box_lo, box_hi)

    def solve(self, problem: Assembled, nominal: np.ndarray) -> SolveOutcome:
        n = self.size
        self._c[:n] = -self.weights * nominal
        self._lb[:n] = problem.lb
        self._ub[:n] = problem.ub
        out = self.backend.solve(QPData(self._c, self._lb, self._ub, self._G_full, problem.gl, problem.gu))
        if out.x is not None:
            out.x = out.x[:n]
        return out

    def satisfies(self, problem: Assembled, x: np.ndarray, tol: float = 0.0) -> bool:
        """Whether ``x`` meets every row (soft ones with zero slack) to ``tol``."""
        if not ((x >= problem.lb - tol) & (x <= problem.ub + tol)).all():
            return False
        gx = problem.G @ x
        return bool(((gx >= problem.gl - tol) & (gx <= problem.gu + tol)).all())

    def hard_general_violation(self, problem: Assembled, x: np.ndarray) -> float:
        """Largest violation of the general rows that have no slack (0 when there are none)."""
        worst = 0.0
        for lim, off in zip(self.general_limits, self.offsets, strict=True):
            if lim.soft:
                continue
            end = off + lim.count
            gx = problem.G[off:end] @ x
            worst = max(worst, float(np.max(problem.gl[off:end] - gx, initial=0.0)),
                        float(np.max(gx - problem.gu[off:end], initial=0.0)))
        return worst

    def active(self, problem: Assembled, x: np.ndarray, tol: float = 1e-7) -> tuple[str, ...]:
        """Names of the limits with at least one row at (or beyond) a bound."""
        v = x[self._box_cols]
        box_hit = self._box_owner[(v >= problem.box_hi - tol) | (v <= problem.box_lo + tol)]
        gx = problem.G @ x
        general_hit = self._general_owner[(gx >= problem.gu - tol) | (gx <= problem.gl + tol)]
        return tuple([self.box_limits[i].name for i in np.unique(box_hit)]
                     + [self.general_limits[i].name for i in np.unique(general_hit)])

    def soft_violation(self, problem: Assembled, x: np.ndarray) -> float:
        if self.m == 0:
            return 0.0
        gx = problem.G @ x
        return float(max(np.max(problem.gl - gx), np.max(gx - problem.gu), 0.0))
