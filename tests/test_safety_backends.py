"""QP backends: OSQP's optimum agrees with the active-set solvers' on random filter problems; selection."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.config.cell import load_cell_config
from dpaftg_ctrl.safety import SafetyFilter
from dpaftg_ctrl.safety.backends import OsqpBackend, QPData, available_backends, make_backend
from dpaftg_ctrl.safety.benchmark import random_samples, trajectory_samples
from dpaftg_ctrl.safety.qp import CompactingBackend

CELL = load_cell_config("configs/cells/sim_pair.yaml")


def _compare(samples, other: str) -> tuple[float, int]:
    osqp = SafetyFilter.from_config(CELL, backend=OsqpBackend(time_limit_s=0.0))  # accuracy, not timing
    ref = SafetyFilter.from_config(CELL, backend=other)
    worst, solved = 0.0, 0
    for s in samples:
        a = osqp.filter(s.state, s.nominal)
        b = ref.filter(s.state, s.nominal)
        assert not a.braking, a.event
        assert not b.braking, b.event
        solved += a.solve_time_s > 0
        worst = max(worst, *(float(np.max(np.abs(a.command[n] - b.command[n]))) for n in a.command))
    return worst, solved


def test_osqp_agrees_with_daqp_on_1000_random_problems() -> None:
    samples = random_samples(CELL, 1000, seed=7)
    worst, solved = _compare(samples, "daqp")
    assert solved > 900  # the random nominal commands almost always need a solve
    assert worst <= 1e-5


def test_osqp_agrees_with_quadprog_along_a_trajectory() -> None:
    worst, solved = _compare(trajectory_samples(CELL, 600, seed=3), "quadprog")
    assert solved > 100
    assert worst <= 1e-5


def test_backend_selected_by_config() -> None:
    cell = CELL.model_copy(update={"safety": CELL.safety.model_copy(update={"backend": "daqp"})})
    assert SafetyFilter.from_config(cell).backend_name == "daqp"
    assert SafetyFilter.from_config(CELL).backend_name == "osqp"


def test_available_backends_and_refusal() -> None:
    names = available_backends()
    assert {"osqp", "daqp", "quadprog"} <= set(names)
    with pytest.raises(ValueError, match="install"):
        make_backend("no_such_solver")


def test_shortcuts_give_the_qp_optimum() -> None:
    """The unchanged and the clipped nominal (taken without a solve) equal what the solver would return."""
    f = SafetyFilter.from_config(CELL, backend="daqp")
    shortcut = 0
    for s in trajectory_samples(CELL, 400, seed=11):
        res = f.filter(s.state, s.nominal)
        assert not res.braking
        if res.solve_time_s > 0:
            continue
        shortcut += 1
        q, prev, wrenches = f._read_state(s.state)
        ctx = f._context(s.state, q, prev, wrenches)
        problem = f.qp.assemble(ctx, f._relax)
        qn = f._gather(s.nominal, "nominal")
        out = f.qp.solve(problem, qn)
        assert out.ok
        x = np.concatenate([res.command[n] for n in f.robot_names])
        np.testing.assert_allclose(x, out.x, atol=1e-6)
    assert shortcut > 100


def test_the_compact_problem_has_the_full_problems_optimum() -> None:
    """The arm-distance rows that are off drop out (with their slack) into a compact problem of 8 of them; its
    optimum is the full problem's, and a tick with more rows on solves the full problem."""
    f = SafetyFilter.from_config(CELL, backend="daqp")  # exact active-set answers: compare to 1e-9
    backend = f.qp.backend
    assert isinstance(backend, CompactingBackend) and backend.groups[0][1:] == (30, 8)
    seen = []
    solve = backend.solve

    def capture(data: QPData):
        seen.append(QPData(*(np.array(v, copy=True) for v in (data.c, data.lb, data.ub, data.G, data.gl,
                                                                   data.gu))))
        return solve(data)

    backend.solve = capture
    for s in random_samples(CELL, 400, seed=5):
        f.filter(s.state, s.nominal)
    backend.solve = solve
    start, count, slots = backend.groups[0]
    on = [int(((d.gl[start:start + count] > -1e19) | (d.gu[start:start + count] < 1e19)).sum()) for d in seen]
    assert sum(1 <= k <= slots for k in on) > 20 and any(k > slots for k in on)  # both paths taken
    full = make_backend("daqp")
    full.setup(backend.p_diag, backend.g_mask)
    for data, k in zip(seen, on, strict=True):
        rows = backend.select(data.gl, data.gu)
        assert (rows is None) == (k > slots)
        a, b = backend.solve(data), full.solve(data)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.x[:14], b.x[:14], atol=1e-9)
