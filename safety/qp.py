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

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dpaftg_ctrl.safety.backends import QPBackend, QPData, SolveOutcome
from dpaftg_ctrl.safety.context import TickContext
from dpaftg_ctrl.safety.limits.base import Limit
from dpaftg_ctrl.safety.rows import INACTIVE

__all__ = ["Assembled", "CompactingBackend", "SafetyQP"]


@dataclass(slots=True)
class Assembled:
    """One tick's problem over the joint velocities (slack columns excluded). ``G``, ``box_lo`` and ``box_hi``
    are the QP's own buffers: valid until the next ``assemble``."""

    lb: np.ndarray
    ub: np.ndarray
    G: np.ndarray
    gl: np.ndarray
    gu: np.ndarray
    box_lo: np.ndarray  # every box row stacked (before intersecting), for the active set
    box_hi: np.ndarray
    relaxed: np.ndarray | None = None  # per joint: acceleration bound given up for the position bound (rad/s)

    def box_gap(self) -> float:
        """Largest ``lb - ub``: > 0 means the hard box is empty (infeasible)."""
        return float((self.lb - self.ub).max())

    def close_rounding_gaps(self) -> None:
        """Make intervals with lb slightly above ub (rounding) the single point between them."""
        bad = self.lb > self.ub
        mid = 0.5 * (self.lb[bad] + self.ub[bad])
        self.lb[bad] = mid
        self.ub[bad] = mid

    def finite(self) -> bool:
        """No NaN anywhere (a NaN poisons the sums; infinite bounds are allowed only as +-inf in lb/ub)."""
        total = self.G.sum() + self.gl.sum() + self.gu.sum()
        return bool(np.isfinite(total) and not np.isnan(self.lb.sum() + self.ub.sum()))


def _rows_max(m: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Column-wise max of rows start..stop-1 (pairwise ufuncs: cheaper than a reduction for a few rows)."""
    out = m[start].copy()
    for i in range(start + 1, stop):
        np.maximum(out, m[i], out=out)
    return out


def _rows_min(m: np.ndarray, start: int, stop: int) -> np.ndarray:
    out = m[start].copy()
    for i in range(start + 1, stop):
        np.minimum(out, m[i], out=out)
    return out


OFF = 0.1 * INACTIVE  # a general row with both bounds beyond this is off this tick


class CompactingBackend(QPBackend):
    """Solves on a compact copy of the problem whenever it can. Some limits have many rows of which only a few
    are on at a time (``Limit.sparse_slots``: the arm-distance rows, one pair of rows per capsule pair): their
    rows that are off this tick (both bounds infinite) drop out together with their slack, which is exact (an
    unbounded row never binds, and its free, penalised slack is 0 at the optimum), and the compact problem
    keeps ``sparse_slots`` rows of each such limit: the rows that are on, in row order, then off ones. A tick
    with more rows on than that solves the full problem. Each is a persistent problem of fixed sparsity
    pattern, warm-started from its own last solve. OSQP's work per iteration grows with the rows (30 mostly
    empty distance rows made every solve ~3x slower); the active-set solvers do not care either way."""

    def __init__(self, full: QPBackend, compact: QPBackend, size: int, groups: Sequence[tuple[int, int, int]]) -> None:
        self.full, self.compact, self.size = full, compact, size
        self.groups = [(int(a), int(k), int(slots)) for a, k, slots in groups]  # (first row, rows, slots)
        self.name = full.name

    def _setup(self) -> None:
        size, mask = self.size, self.g_mask
        self.full.setup(self.p_diag, mask)
        grouped = np.zeros(self.m, dtype=bool)
        for start, count, _ in self.groups:
            grouped[start:start + count] = True
        self._fixed = np.flatnonzero(~grouped)  # the other limits' rows, always there
        # the compact rows: those, then each group's slots (shaped like any of its rows)
        template = np.concatenate([self._fixed] + [np.arange(a, a + slots) for a, _, slots in self.groups])
        slack_col = np.full(self.m, -1)  # the slack column of each soft row of the full problem
        rows, cols = np.nonzero(mask[:, size:])
        slack_col[rows] = size + cols
        soft = np.flatnonzero(slack_col[template] >= 0)  # compact rows with a slack
        mc, nc = template.shape[0], size + soft.shape[0]
        cmask = np.zeros((mc, nc), dtype=bool)
        cmask[:, :size] = mask[template, :size]  # a limit's rows all share its columns
        cmask[soft, size + np.arange(soft.shape[0])] = True
        self._soft, self._soft_cols, self._slack_col = soft, size + np.arange(soft.shape[0]), slack_col
        self.compact.setup(np.concatenate([self.p_diag[:size], self.p_diag[slack_col[template[soft]]]]), cmask)
        self._G = np.zeros((mc, nc))
        self._c = np.zeros(nc)
        self._lb = np.full(nc, -np.inf)
        self._ub = np.full(nc, np.inf)

    def select(self, gl: np.ndarray, gu: np.ndarray) -> np.ndarray | None:
        """The full problem's rows that make up the compact one this tick, or None (too many rows on)."""
        parts = [self._fixed]
        for start, count, slots in self.groups:
            on = (gl[start:start + count] > -OFF) | (gu[start:start + count] < OFF)
            idx = np.flatnonzero(on)
            if idx.shape[0] > slots:
                return None
            if idx.shape[0] < slots:
                idx = np.concatenate((idx, np.flatnonzero(~on)[: slots - idx.shape[0]]))
            parts.append(start + idx)
        return np.concatenate(parts)

    def solve(self, data: QPData) -> SolveOutcome:
        rows = self.select(data.gl, data.gu)
        if rows is None:
            return self.full.solve(data)
        n, G = self.size, self._G
        G[:, :n] = data.G[rows, :n]
        soft = rows[self._soft]
        G[self._soft, self._soft_cols] = data.G[soft, self._slack_col[soft]]
        self._c[:n], self._lb[:n], self._ub[:n] = data.c[:n], data.lb[:n], data.ub[:n]
        return self.compact.solve(QPData(self._c, self._lb, self._ub, G, data.gl[rows], data.gu[rows]))

    def reset(self) -> None:
        self.full.reset()
        self.compact.reset()

    def forget(self) -> None:
        self.full.forget()
        self.compact.forget()


class SafetyQP:
    def __init__(self, size: int, limits: Sequence[Limit], weights: np.ndarray, slack_penalty: float,
                 backend: QPBackend) -> None:
        self.size = size
        self.limits = list(limits)
        # First the box rows that intersect first (position, velocity), then those that may yield
        # (acceleration): each group is then a plain slice of the box matrices.
        boxes = [lim for lim in self.limits if lim.is_box]
        self.box_limits = ([lim for lim in boxes if not lim.yields_to_position]
                           + [lim for lim in boxes if lim.yields_to_position])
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
        self.has_hard_general = any(not lim.soft for lim in self.general_limits)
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
        # Box rows live in (limits, size) matrices, +-inf outside each limit's columns: the intersection is
        # one max and one min per priority group.
        nbox = len(self.box_limits)
        self._box_lo = np.full((nbox, size), -np.inf)
        self._box_hi = np.full((nbox, size), np.inf)
        later = np.array([lim.yields_to_position for lim in self.box_limits], dtype=bool)
        self._n_first = int((~later).sum())
        self._varying = [i for i, lim in enumerate(self.box_limits) if not lim.constant]
        for i, lim in enumerate(self.box_limits):
            if lim.constant:
                r = lim.rows(None)  # type: ignore[arg-type]  # constant rows do not read the context
                self._box_lo[i, r.columns] = r.lo
                self._box_hi[i, r.columns] = r.hi
        self._general_starts = np.array(self.offsets, dtype=np.int64)
        sparse = [(self.offsets[i], lim.count, lim.sparse_slots) for i, lim in enumerate(self.general_limits)
                  if getattr(lim, "sparse_slots", None) is not None and lim.sparse_slots < lim.count]
        if sparse:
            backend = CompactingBackend(backend, copy.copy(backend), size, sparse)
        self.backend = backend
        backend.setup(np.concatenate([self.weights, np.ones(n_slack)]), mask)

    def assemble(self, ctx: TickContext, relax: np.ndarray | None = None) -> Assembled:
        """Stack this tick's rows. Box rows intersect in priority order: position and velocity rows first,
        then the acceleration rows; where an acceleration row misses the position/velocity interval by at
        most ``relax`` (per joint, rad/s) the joint takes the nearest point of that interval instead (the
        previous command was at the braking bound and the measured q moved on by encoder noise)."""
        box_lo, box_hi = self._box_lo, self._box_hi  # (limits, size), +-inf outside each limit's columns
        for i in self._varying:  # constant rows (e.g. the velocity limits) were written once, at construction
            r = self.box_limits[i].rows(ctx)
            box_lo[i, r.columns] = r.lo
            box_hi[i, r.columns] = r.hi
        k, nb = self._n_first, len(self.box_limits)
        lb, ub = _rows_max(box_lo, 0, k), _rows_min(box_hi, 0, k)
        relaxed = None
        if k < nb:
            llo, lhi = _rows_max(box_lo, k, nb), _rows_min(box_hi, k, nb)
            miss = np.maximum(llo - ub, lb - lhi)  # > 0: the later interval misses [lb, ub] by this much
            if relax is not None and miss.max() > 0.0:
                ok = (miss > 0.0) & (miss <= relax)
                if ok.any():
                    relaxed = np.where(ok, miss, 0.0)
                    point = np.where(llo > ub, ub, lb)  # nearest point of [lb, ub] to the later interval
                    llo = np.where(ok, point, llo)
                    lhi = np.where(ok, point, lhi)
            np.maximum(lb, llo, out=lb)
            np.minimum(ub, lhi, out=ub)
        gl = np.empty(self.m)
        gu = np.empty(self.m)
        G = self._G
        for lim, off in zip(self.general_limits, self.offsets, strict=True):
            r = lim.rows(ctx)
            end = off + lim.count
            G[off:end, r.columns] = r.A
            gl[off:end] = r.lo
            gu[off:end] = r.hi
        return Assembled(lb, ub, G, gl, gu, box_lo, box_hi, relaxed)

    def solve(self, problem: Assembled, nominal: np.ndarray) -> SolveOutcome:
        n = self.size
        self._c[:n] = -self.weights * nominal
        self._lb[:n] = problem.lb
        self._ub[:n] = problem.ub
        out = self.backend.solve(QPData(self._c, self._lb, self._ub, self._G_full, problem.gl, problem.gu))
        if out.x is not None:
            out.x = out.x[:n]
        return out

    def satisfies(self, problem: Assembled, x: np.ndarray, gx: np.ndarray, tol: float = 0.0) -> bool:
        """Whether ``x`` (with ``gx = G x``) meets every row (soft ones with zero slack) to ``tol``."""
        return bool(((x >= problem.lb - tol) & (x <= problem.ub + tol)).all()
                    and ((gx >= problem.gl - tol) & (gx <= problem.gu + tol)).all())

    def hard_general_violation(self, problem: Assembled, gx: np.ndarray) -> float:
        """Largest violation of the general rows that have no slack (0 when there are none)."""
        worst = 0.0
        for lim, off in zip(self.general_limits, self.offsets, strict=True):
            if lim.soft:
                continue
            end = off + lim.count
            worst = max(worst, float(np.max(problem.gl[off:end] - gx[off:end], initial=0.0)),
                        float(np.max(gx[off:end] - problem.gu[off:end], initial=0.0)))
        return worst

    def active(self, problem: Assembled, x: np.ndarray, gx: np.ndarray, tol: float = 1e-7) -> tuple[str, ...]:
        """Names of the limits with at least one row at (or beyond) a bound."""
        box_hit = ((x >= problem.box_hi - tol) | (x <= problem.box_lo + tol)).any(axis=1)
        names = [lim.name for lim, hit in zip(self.box_limits, box_hit, strict=True) if hit]
        if self.m:
            rows_hit = (gx >= problem.gu - tol) | (gx <= problem.gl + tol)
            hit = np.logical_or.reduceat(rows_hit, self._general_starts)
            names += [lim.name for lim, h in zip(self.general_limits, hit, strict=True) if h]
        return tuple(names)

    def soft_violation(self, problem: Assembled, gx: np.ndarray) -> float:
        """Largest violation of a general row (m/s for the built-in soft rows)."""
        if self.m == 0:
            return 0.0
        return float(max((problem.gl - gx).max(), (gx - problem.gu).max(), 0.0))
