"""QP solvers behind one small interface, for the problem the filter builds every tick:

    minimise 1/2 x' diag(P) x + c' x   subject to   lb <= x <= ub,   gl <= G x <= gu

``G`` has a sparsity pattern fixed at ``setup`` (values change, structure never does). Backends:

- ``osqp``: a persistent ``osqp.OSQP`` problem (box rows as identity rows on top of G), updated in place and
  warm-started; tight tolerances with polishing.
- ``daqp``: a persistent ``daqp.Model`` (box rows as simple bounds), warm-started from the last active set.
- ``quadprog``: stateless dense Goldfarb-Idnani; inactive (infinite) rows are dropped.
- any other qpsolvers name that is installed (proxqp, clarabel, piqp, ...): through ``qpsolvers.solve_qp``.

A backend never raises for a numerical failure: it reports ``ok=False`` with a status string. ``reset()``
drops the warm start (needed after any failure: a poisoned warm start keeps OSQP failing on good data).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = ["BACKENDS", "QPBackend", "QPData", "SolveOutcome", "available_backends", "make_backend"]

BIG = 1.0e30  # what the solvers treat as infinite


@dataclass(slots=True)
class QPData:
    """One tick's numbers: linear cost ``c``, variable bounds, general rows ``G`` and their bounds."""

    c: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    G: np.ndarray
    gl: np.ndarray
    gu: np.ndarray


@dataclass(slots=True)
class SolveOutcome:
    x: np.ndarray | None
    ok: bool
    status: str
    iterations: int = 0


class QPBackend(abc.ABC):
    name: str

    def setup(self, p_diag: np.ndarray, g_mask: np.ndarray) -> None:
        """Fix the problem's size, its (diagonal) Hessian and the sparsity pattern of G."""
        self.p_diag = np.asarray(p_diag, dtype=np.float64)
        self.g_mask = np.asarray(g_mask, dtype=bool)
        self.n = self.p_diag.shape[0]
        self.m = self.g_mask.shape[0]
        self._setup()

    @abc.abstractmethod
    def _setup(self) -> None: ...

    @abc.abstractmethod
    def solve(self, data: QPData) -> SolveOutcome: ...

    def reset(self) -> None:  # noqa: B027 - stateless backends have nothing to reset
        """Forget the warm start."""

    def forget(self) -> None:
        """Forget everything earlier problems left behind, so that the next answer depends on its problem
        alone (the testing kit replays cases one by one); by default the warm start is all there is."""
        self.reset()


class OsqpBackend(QPBackend):
    name = "osqp"
    # Tolerances: the ADMM iterate only has to find the active set; polishing then solves the reduced KKT
    # system (exact to ~1e-12 in practice) and the filter projects the last residue onto the box rows.
    # eps_rel matters: with heavily penalised slack the duals reach 1e3-1e4, and a purely absolute dual
    # tolerance of 1e-6 then needs thousands of iterations. The problem is always feasible (free slack,
    # non-empty box), so infeasibility detection is made strict.
    SETTINGS: ClassVar[dict[str, Any]] = dict(
        eps_abs=1e-6, eps_rel=1e-6, eps_prim_inf=1e-9, eps_dual_inf=1e-9, polishing=True, polish_refine_iter=5,
        max_iter=20000, warm_starting=True, verbose=False, check_termination=5)

    def __init__(self, time_limit_s: float = 0.0) -> None:
        self.time_limit_s = float(time_limit_s)  # 0: none; otherwise a solve that runs longer fails

    def _setup(self) -> None:
        import osqp
        import scipy.sparse as sp

        mask = np.vstack([np.eye(self.n, dtype=bool), self.g_mask])
        # Element ids (1-based) in a CSC matrix reveal the CSC order of G's entries.
        ids = np.zeros(mask.shape)
        ids[mask] = np.arange(1, mask.sum() + 1)
        csc = sp.csc_matrix(ids)
        csc.sort_indices()
        order = csc.data.astype(np.int64) - 1
        rows, cols = np.nonzero(mask)
        rows, cols = rows[order], cols[order]
        self._is_g = rows >= self.n
        self._g_rows = rows[self._is_g] - self.n
        self._g_cols = cols[self._is_g]
        self._g_pos = np.flatnonzero(self._is_g)  # where G's entries sit in A's CSC data
        self._g_flat = self._g_rows * self.n + self._g_cols  # and where they sit in G (row-major, n columns)
        self._ax = np.ones(csc.nnz)
        self._A = sp.csc_matrix((self._ax.copy(), csc.indices, csc.indptr), shape=mask.shape)
        self._P = sp.csc_matrix(np.diag(self.p_diag))
        self._l = np.empty(self.n + self.m)
        self._u = np.empty(self.n + self.m)
        self._osqp_module = osqp
        self._build()

    def _build(self) -> None:
        self._solver = self._osqp_module.OSQP()
        limit = {"time_limit": self.time_limit_s} if self.time_limit_s > 0 else {}
        self._solver.setup(self._P, np.zeros(self.n), self._A, np.full(self.n + self.m, -BIG),
                           np.full(self.n + self.m, BIG), **self.SETTINGS, **limit)
        self._solved = self._osqp_module.SolverStatus.OSQP_SOLVED
        self._used = False

    def reset(self) -> None:
        self._solver.warm_start(x=np.zeros(self.n), y=np.zeros(self.n + self.m))

    def forget(self) -> None:
        """Also the step size ADMM adapted on earlier problems: a fresh solver, where one has solved since."""
        if self._used:
            self._build()

    def solve(self, data: QPData) -> SolveOutcome:
        c, lb, ub, G, gl, gu = data.c, data.lb, data.ub, data.G, data.gl, data.gu
        ax = self._ax
        ax[self._g_pos] = G.ravel()[self._g_flat]
        lo, hi = self._l, self._u
        lo[: self.n] = lb
        lo[self.n:] = gl
        hi[: self.n] = ub
        hi[self.n:] = gu
        np.maximum(lo, -BIG, out=lo)  # np.clip's Python wrapper costs more than the solve's vector updates
        np.minimum(hi, BIG, out=hi)
        # The compiled solver directly: the wrapper's update() re-reads constants and keeps a derivative cache
        # on every call (a third of the solve time at this size); bounds are already clipped above.
        inner = self._solver._solver
        self._used = True
        # Both updates return OSQP's exit flag (0: done): a refused update (bounds out of order, a matrix of
        # another size) leaves the problem partly updated, so a solve would answer an older problem. A failed
        # update is a failed solve, and the solver is rebuilt from scratch for the next tick.
        code = inner.update_data_vec(q=c, l=lo, u=hi)
        what = "update_data_vec"
        if code in (0, None):
            code = inner.update_data_mat(P_x=None, P_i=None, A_x=ax, A_i=None)
            what = "update_data_mat"
        if code not in (0, None):
            self._build()
            return SolveOutcome(None, False, f"osqp {what} failed (exit flag {code})")
        inner.solve()
        info = inner.info
        if info.status_val != self._solved:  # a warm start from an unrelated problem can stall ADMM: retry cold
            self.reset()
            inner.solve()
            info = inner.info
        if info.status_val != self._solved:
            self.reset()
            return SolveOutcome(None, False, str(info.status), int(info.iter))
        return SolveOutcome(np.array(inner.solution.x), True, "solved", int(info.iter))


class DaqpBackend(QPBackend):
    name = "daqp"

    def _setup(self) -> None:
        import daqp

        self._daqp = daqp
        self._H = np.diag(self.p_diag)
        self._G = np.zeros((self.m, self.n))
        self._bu = np.empty(self.n + self.m)
        self._bl = np.empty(self.n + self.m)
        self._sense = np.zeros(self.n + self.m, dtype=np.int32)
        self._model = None

    def reset(self) -> None:
        self._model = None

    def solve(self, data: QPData) -> SolveOutcome:
        c, lb, ub, G, gl, gu = data.c, data.lb, data.ub, data.G, data.gl, data.gu
        bu, bl = self._bu, self._bl
        bu[: self.n] = ub
        bu[self.n:] = gu
        bl[: self.n] = lb
        bl[self.n:] = gl
        np.minimum(bu, BIG, out=bu)
        np.maximum(bl, -BIG, out=bl)
        G = np.ascontiguousarray(G, dtype=np.float64)
        if self._model is None:
            model = self._daqp.Model()
            flag, _ = model.setup(self._H, c, G, bu, bl, self._sense.copy())
            if flag < 0:
                return SolveOutcome(None, False, f"daqp setup failed ({flag})")
            self._model = model
        else:
            flag = self._model.update(f=c, A=G, bupper=bu, blower=bl)
            if flag < 0:
                self._model = None
                return SolveOutcome(None, False, f"daqp update failed ({flag})")
        x, _, exitflag, info = self._model.solve()
        if exitflag != 1:
            self._model = None
            return SolveOutcome(None, False, f"daqp exitflag {exitflag}", int(info.get("iterations", 0)))
        return SolveOutcome(np.array(x), True, "solved", int(info.get("iterations", 0)))


class QuadprogBackend(QPBackend):
    name = "quadprog"

    def _setup(self) -> None:
        import quadprog

        self._solve_qp = quadprog.solve_qp
        self._H = np.diag(self.p_diag)
        self._eye = np.eye(self.n)

    def solve(self, data: QPData) -> SolveOutcome:
        c, lb, ub, G, gl, gu = data.c, data.lb, data.ub, data.G, data.gl, data.gu
        # quadprog: minimise 1/2 x'Hx - a'x subject to C' x >= b
        blocks, rhs = [], []
        for mat, lo, hi in ((self._eye, lb, ub), (G, gl, gu)):
            up, down = np.abs(hi) < BIG, np.abs(lo) < BIG
            blocks += [-mat[up], mat[down]]
            rhs += [-hi[up], lo[down]]
        C = np.vstack(blocks).T
        b = np.concatenate(rhs)
        try:
            x, *_ = self._solve_qp(self._H, -c, C, b, 0)
        except ValueError as exc:  # "constraints are inconsistent, no solution"
            return SolveOutcome(None, False, f"quadprog: {exc}")
        return SolveOutcome(np.asarray(x), True, "solved")


class QpsolversBackend(QPBackend):
    """Any other solver qpsolvers knows (proxqp, clarabel, piqp, ...), stateless."""

    def __init__(self, solver: str) -> None:
        self.name = solver

    def _setup(self) -> None:
        import qpsolvers

        self._qpsolvers = qpsolvers
        self._H = np.diag(self.p_diag)

    def solve(self, data: QPData) -> SolveOutcome:
        c, lb, ub, G, gl, gu = data.c, data.lb, data.ub, data.G, data.gl, data.gu
        up, down = gu < BIG, gl > -BIG
        Gi = np.vstack([G[up], -G[down]])
        h = np.concatenate([gu[up], -gl[down]])
        problem = self._qpsolvers.Problem(self._H, c, Gi, h, lb=np.maximum(lb, -BIG), ub=np.minimum(ub, BIG))
        solution = self._qpsolvers.solve_problem(problem, solver=self.name)
        if not solution.found or solution.x is None:
            return SolveOutcome(None, False, f"{self.name}: not found")
        return SolveOutcome(np.asarray(solution.x), True, "solved")


BACKENDS: dict[str, type[QPBackend]] = {"osqp": OsqpBackend, "daqp": DaqpBackend, "quadprog": QuadprogBackend}


def available_backends() -> list[str]:
    """Names make_backend accepts on this installation."""
    import qpsolvers

    return sorted(set(BACKENDS) | set(qpsolvers.available_solvers))


def make_backend(name: str, time_limit_s: float = 0.0) -> QPBackend:
    """A backend by name; a clear ValueError when it is not installed. ``time_limit_s`` bounds an OSQP solve
    (the iterative solver; the active-set ones finish in a bounded number of steps on these sizes)."""
    if name == "osqp":
        return OsqpBackend(time_limit_s)
    if name in BACKENDS:
        return BACKENDS[name]()
    import qpsolvers

    if name in qpsolvers.available_solvers:
        return QpsolversBackend(name)
    raise ValueError(f"QP backend '{name}' is not available here (installed: {available_backends()}); "
                     f"install its package or choose another safety.backend")
