"""The limit classes on their own: geometry, directions and first-order accuracy of their rows."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dpaftg_ctrl.config.cell import load_cell_config
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.safety import FilterState, SafetyFilter
from dpaftg_ctrl.safety.context import TickContext
from dpaftg_ctrl.safety.limits import (
    ArmDistance,
    ContactForceBarrier,
    Limit,
    LowPassForce,
    WorkspaceBox,
    barrier_rate,
    braking_velocity,
    segment_distances,
)
from dpaftg_ctrl.safety.limits.distance import closest_and_other_end
from dpaftg_ctrl.safety.rows import Rows
from dpaftg_ctrl.types import Wrench

CELL = load_cell_config("configs/cells/sim_pair.yaml")
HOME = {r.name: np.array(r.initial_q) for r in CELL.robots}


def test_segment_distances_match_brute_force() -> None:
    rng = np.random.default_rng(0)
    p1, q1, p2, q2 = (rng.normal(size=(300, 3)) for _ in range(4))
    q2[:50] = p2[:50] + (q1[:50] - p1[:50]) * rng.uniform(0.5, 2, (50, 1))  # parallel pairs too
    dist, s, t = segment_distances(p1, q1, p2, q2)
    grid = np.linspace(0, 1, 401)
    a = p1[:, None, :] + grid[None, :, None] * (q1 - p1)[:, None, :]
    b = p2[:, None, :] + grid[None, :, None] * (q2 - p2)[:, None, :]
    brute = np.linalg.norm(a[:, :, None, :] - b[:, None, :, :], axis=-1).min(axis=(1, 2))
    assert np.all(dist <= brute + 1e-12)
    assert np.all(brute - dist < 5e-3)
    closest = np.linalg.norm(p1 + s[:, None] * (q1 - p1) - p2 - t[:, None] * (q2 - p2), axis=1)
    np.testing.assert_allclose(closest, dist, atol=1e-12)
    assert np.all((s >= 0) & (s <= 1) & (t >= 0) & (t <= 1))


def test_barrier_rate_is_rate_independent() -> None:
    assert barrier_rate(10.0, 1e-4) == pytest.approx(10.0, rel=1e-3)
    for dt in (1 / 60, 1 / 1000):
        # After one second of the discrete barrier at its bound, the gap shrank by exp(-rate).
        gap = (1.0 - barrier_rate(10.0, dt) * dt) ** round(1 / dt)
        assert gap == pytest.approx(np.exp(-10.0), rel=1e-6)
    assert barrier_rate(1e6, 1 / 60) * (1 / 60) <= 1.0


def _context(f: SafetyFilter, q: dict, wrenches=None) -> TickContext:
    for name, arm in f.arms.items():
        arm.update(q[name])
    return TickContext(0.0, f.dt, f.arms, np.zeros(f.layout.size), wrenches or {})


def _limit(f: SafetyFilter, kind: type):
    return next(lim for lim in f.limits if isinstance(lim, kind))


def _toward_each_other(f: SafetyFilter, q: dict, speed: float) -> np.ndarray:
    """Joint velocities driving both tool points at each other at ``speed`` m/s each."""
    out = []
    models = {r.name: RobotModel(r.base_pose.matrix()) for r in CELL.robots}
    tips = {}
    for n, m in models.items():
        m.update(q[n])
        tips[n] = m.frame_position(f.arms[n].tool_frame)
    u = tips["gripper_arm"] - tips["chisel_arm"]
    u /= np.linalg.norm(u)
    for n, sign in (("chisel_arm", 1.0), ("gripper_arm", -1.0)):
        out.append(np.linalg.pinv(models[n].frame_jacobian(f.arms[n].tool_frame)[:3]) @ (sign * speed * u))
    return np.concatenate(out)


def _point_gaps(dist: ArmDistance, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Surface gap of every row's point pair at fixed segment parameters (after ``dist`` was updated)."""
    m = dist._points[dist._plus] - dist._points[dist._minus]
    gap = m[:, 2] + s[:, :, None] * m[:, 0] - t[:, :, None] * m[:, 1]
    return (np.linalg.norm(gap, axis=-1) - dist._radii).reshape(-1) - dist.min_distance


def test_distance_rows_are_the_rates_of_their_point_gaps() -> None:
    """Each on row's A qd is the rate of its point pair's gap (at the closest points: of the capsules' gap)."""
    f = SafetyFilter.from_config(CELL)
    dist = _limit(f, ArmDistance)
    rng = np.random.default_rng(2)
    q = {n: v.copy() for n, v in HOME.items()}
    q["chisel_arm"][0], q["gripper_arm"][0] = 0.5, -0.5  # swing both arms toward each other (17 cm apart)
    ctx = _context(f, q)
    ctx.qd_prev = _toward_each_other(f, q, 0.5)  # closing fast: the near rows cannot be left off
    rows = dist.rows(ctx)
    n = dist.count // 2
    on = np.flatnonzero(rows.lo > -1e19)
    assert on.size >= 3 and np.any(on < n) and np.any(on >= n)  # several pairs, and other ends too
    closest = dist.last_gaps[:n].copy()
    s, t, *_ = closest_and_other_end(dist._points[dist._plus] - dist._points[dist._minus])
    h0 = _point_gaps(dist, s, t)
    np.testing.assert_allclose(h0, dist.last_gaps, atol=1e-12)
    for _ in range(3):
        qd = rng.normal(size=14) * 0.3
        eps = 1e-6
        _context(f, {"chisel_arm": q["chisel_arm"] + eps * qd[:7], "gripper_arm": q["gripper_arm"] + eps * qd[7:]})
        dist._update_points()
        rate = (_point_gaps(dist, s, t) - h0) / eps
        np.testing.assert_allclose(rows.A[on] @ qd, rate[on], rtol=1e-4, atol=1e-7)
        dist.rows(_context(f, {"chisel_arm": q["chisel_arm"] + eps * qd[:7],
                               "gripper_arm": q["gripper_arm"] + eps * qd[7:]}))
        on_closest = on[on < n]
        np.testing.assert_allclose((dist.last_gaps[:n] - closest)[on_closest] / eps, rate[on_closest], rtol=1e-4,
                                   atol=1e-7)


def test_distance_bound_is_the_barrier_and_the_braking_bound() -> None:
    f = SafetyFilter.from_config(CELL)
    dist = _limit(f, ArmDistance)
    h = np.array([-0.01, 0.0, 1e-5, 0.005, 0.02, 0.1, 0.3])
    decel = np.full(h.shape, 2.0)
    bound = dist.bound(h, decel, f.dt)
    gain = barrier_rate(CELL.safety.distance_rate, f.dt)
    assert bound[0] == pytest.approx(gain * h[0])  # beyond: the barrier's return
    inside = h >= 0
    assert np.all(bound[inside] >= 0.0)  # standing still is always allowed
    np.testing.assert_allclose(bound[inside], np.maximum(np.minimum(gain * h, braking_velocity(h, decel, f.dt)),
                                                         0.0)[inside])
    assert bound[-1] == pytest.approx(braking_velocity(h, decel, f.dt)[-1])  # far: braking, not the barrier


def test_far_apart_arms_get_no_distance_row() -> None:
    f = SafetyFilter.from_config(CELL)
    rows = _limit(f, ArmDistance).rows(_context(f, HOME))
    assert np.all(rows.lo <= -1e19) and np.all(rows.A == 0)


def _gap_jacobian(f: SafetyFilter, dist: ArmDistance, q: dict, eps: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Every capsule pair's gap and its Jacobian over both arms' joints, by finite differences of the exact
    segment distances (nothing of the rows' own algebra)."""
    _context(f, q)
    h0 = dist.surface_distances()[0] - dist.min_distance
    jac = np.zeros((h0.shape[0], 14))
    for j in range(14):
        qj = {"chisel_arm": q["chisel_arm"].copy(), "gripper_arm": q["gripper_arm"].copy()}
        (qj["chisel_arm"] if j < 7 else qj["gripper_arm"])[j % 7] += eps
        _context(f, qj)
        jac[:, j] = (dist.surface_distances()[0] - dist.min_distance - h0) / eps
    return h0, jac


def test_every_pair_that_can_close_faster_than_its_bound_has_a_row() -> None:
    """The old defect: only the nearest ``distance_rows`` pairs had rows, so a third pair closing fast was
    unconstrained. Now a pair's closest-point row is off only where the acceleration box alone keeps its gap
    from closing faster than its braking bound (the row could not bind)."""
    f = SafetyFilter.from_config(CELL)
    dist = _limit(f, ArmDistance)
    n = dist.count // 2
    step = dist.accel * f.dt * (1.0 + CELL.safety.acceleration_relax)
    rng = np.random.default_rng(5)
    needed = crowded = 0
    for _ in range(40):
        q = {n_: v.copy() for n_, v in HOME.items()}
        q["chisel_arm"][0], q["gripper_arm"][0] = rng.uniform(0.3, 0.6), -rng.uniform(0.3, 0.6)
        q = {k: v + rng.normal(0, 0.1, 7) for k, v in q.items()}
        h, jac = _gap_jacobian(f, dist, q)
        ctx = _context(f, q)
        ctx.qd_prev = _toward_each_other(f, q, rng.uniform(0.0, 0.8)) + rng.normal(0, 0.05, 14)
        rows = dist.rows(ctx)
        reach = jac @ ctx.qd_prev - np.abs(jac) @ step  # the fastest the gap can shrink this tick
        decel = dist.share * (np.abs(jac) @ dist.accel)
        must = reach < -dist.bound(h, decel, f.dt) - 1e-3  # clearly able to close faster than allowed
        needed += int(must.sum())
        crowded += int(must.sum() > 2)
        assert np.all(rows.lo[:n][must] > -1e19), (np.flatnonzero(must), rows.lo[:n])
    assert needed > 40 and crowded >= 5  # three or more pairs at once in 14 of the 40 (before: two rows at most)


def test_the_other_end_of_a_near_parallel_overlap_gets_its_own_row() -> None:
    # two 0.3 m segments, parallel but tilted 2 degrees, 10 cm apart: closest at one end, the other end next
    tilt = np.deg2rad(2.0)
    p1, q1 = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0])
    p2, q2 = np.array([0.05, 0.1, 0.0]), np.array([0.05 + 0.3 * np.cos(tilt), 0.1 + 0.3 * np.sin(tilt), 0.0])
    m = np.stack((q1 - p1, q2 - p2, p1 - p2))[None]
    s, t, _, _, other = closest_and_other_end(m)
    assert other[0]
    assert (s[0, 0], t[0, 0]) == pytest.approx((0.05 / 0.3, 0.0))  # b's start, straight across from a
    # the other end: a's end, over b
    assert (s[1, 0], t[1, 0]) == pytest.approx((1.0, (0.25 * np.cos(tilt) - 0.1 * np.sin(tilt)) / 0.3))
    # crossing segments: the closest points are inside both; no end is near them
    m = np.stack((q1 - p1, np.array([0.0, 0.0, 0.3]), p1 - np.array([0.15, 0.1, -0.15])))[None]
    s, t, *_ = closest_and_other_end(m)
    assert (s[0, 0], t[0, 0]) == pytest.approx((0.5, 0.5))


def test_force_row_blocks_pushing_and_allows_retreat() -> None:
    f = SafetyFilter.from_config(CELL)
    barrier = _limit(f, ContactForceBarrier)
    model = RobotModel(CELL.robot("chisel_arm").base_pose.matrix())
    model.update(HOME["chisel_arm"])
    r = model.frame_pose("ft_sensor")[:3, :3]
    force = 20.0  # N, the surface pushes the tool up (+z world)
    wrench = Wrench(0.0, r.T @ np.array([0.0, 0.0, force]), np.zeros(3))
    rows = barrier.rows(_context(f, HOME, {"chisel_ft": wrench}))
    np.testing.assert_allclose(barrier.force_world, [0, 0, force], atol=1e-9)
    jac = model.frame_jacobian("chisel_tip")[:3]
    down = np.linalg.pinv(jac) @ np.array([0.0, 0.0, -1.0])  # 1 m/s into the surface
    assert rows.A[0] @ down == pytest.approx(1.0, rel=1e-9)
    assert rows.hi[0] == pytest.approx(CELL.safety.force_barrier_gain * (CELL.safety.force_limit - force))
    assert rows.lo[0] < -1e19  # retreat unbounded


def test_force_row_is_off_below_activation() -> None:
    f = SafetyFilter.from_config(CELL)
    barrier = _limit(f, ContactForceBarrier)
    rows = barrier.rows(_context(f, HOME, {"chisel_ft": Wrench(0.0, np.array([0.0, 0.0, 2.0]), np.zeros(3))}))
    assert rows.hi[0] > 1e19


def test_low_pass_follows_its_time_constant() -> None:
    lp = LowPassForce(cutoff_hz=10.0)
    lp.update(0.0, np.zeros(3))
    dt, t, out = 1e-3, 0.0, None
    for _ in range(int(1 / (2 * np.pi * 10.0) / dt)):
        t += dt
        out = lp.update(t, np.array([1.0, 0.0, 0.0]))
    assert out[0] == pytest.approx(1 - np.exp(-t * 2 * np.pi * 10.0), abs=1e-9)
    assert lp.update(t, np.array([100.0, 0, 0]))[0] == out[0]  # the same sample time again: no update


def test_workspace_row_pulls_back_inside() -> None:
    f = SafetyFilter.from_config(CELL)
    box = next(lim for lim in f.limits if isinstance(lim, WorkspaceBox) and lim.robot == "chisel_arm")
    rows = box.rows(_context(f, HOME))
    p = f.arms["chisel_arm"].tool_position
    assert np.all(rows.lo < 0) and np.all(rows.hi > 0)  # home is inside: no motion required
    gain = barrier_rate(CELL.safety.workspace_rate, f.dt)
    np.testing.assert_allclose(rows.hi, gain * (box.upper - p))


def _lowest_when_driven(robot: str, frame: str, velocity: np.ndarray, axis: int, ticks: int) -> float:
    """Drive ``robot``'s ``frame`` from home at the Cartesian ``velocity`` through the filter (the other arm
    still) for ``ticks`` control periods; the lowest coordinate ``axis`` of that frame reached."""
    f = SafetyFilter.from_config(CELL, backend="daqp")
    model = RobotModel(CELL.robot(robot).base_pose.matrix())
    q = {n: v.copy() for n, v in HOME.items()}
    prev = {n: np.zeros(7) for n in q}
    lowest = np.inf
    for k in range(ticks):
        model.update(q[robot])
        push = np.linalg.pinv(model.frame_jacobian(frame)[:3]) @ velocity
        nominal = {n: (push if n == robot else np.zeros(7)) for n in q}
        res = f.filter(FilterState(k * f.dt, q, prev, {}), nominal)
        prev = res.command
        q = {n: q[n] + prev[n] * f.dt for n in q}
        model.update(q[robot])
        lowest = min(lowest, model.frame_position(frame)[axis])
    return lowest


def test_filter_keeps_a_tool_inside_its_box_in_a_rollout() -> None:
    y_min = CELL.safety.workspace["chisel_arm"].min[1]
    # drive the chisel tip toward -y at 0.3 m/s
    lowest = _lowest_when_driven("chisel_arm", "chisel_tip", np.array([0.0, -0.3, 0.0]), axis=1, ticks=300)
    assert lowest >= y_min - 1e-3
    assert lowest <= y_min + 0.01


def test_bench_command_writes_the_json_contract(tmp_path) -> None:
    out = tmp_path / "safety.json"
    subprocess.run([sys.executable, "-m", "dpaftg_ctrl", "bench", "safety", "--samples", "60",
                    "--backends", "osqp,daqp", "--json", str(out)], check=True, capture_output=True, timeout=300)
    data = json.loads(out.read_text())
    for backend in ("osqp", "daqp"):
        for label in ("trajectory", "random"):
            m = data["backends"][backend][label]
            assert {"median_us", "p99_us", "max_violation", "modified_share"} <= set(m)
            assert m["max_violation"] <= 1e-6


class _ElbowSum(Limit):
    """An integrator's limit: a hard general row, |qd_3 + qd_5| <= 0.2 on the chisel arm."""

    soft = False

    def __init__(self, columns: slice) -> None:
        self.name, self.columns, self.count = "elbow_sum", columns, 1
        self._a = np.zeros((1, columns.stop - columns.start))
        self._a[0, [3, 5]] = 1.0

    def rows(self, ctx: TickContext) -> Rows:
        return Rows(self.name, self.columns, np.array([-0.2]), np.array([0.2]), soft=False, A=self._a)


def test_an_added_limit_is_stacked_and_held() -> None:
    f0 = SafetyFilter.from_config(CELL)
    f = SafetyFilter.from_config(CELL, extra_limits=[_ElbowSum(f0.arms["chisel_arm"].columns)])
    rng = np.random.default_rng(3)
    prev = {n: np.zeros(7) for n in HOME}
    for k in range(200):
        nominal = {n: rng.uniform(-1, 1, 7) for n in HOME}
        res = f.filter(FilterState(k * f.dt, HOME, prev, {}), nominal)
        assert not res.braking, res.event
        cmd = res.command["chisel_arm"]
        assert abs(cmd[3] + cmd[5]) <= 0.2 + 1e-6
        prev = res.command
    assert "elbow_sum" in res.active or abs(cmd[3] + cmd[5]) < 0.2


def test_box_limit_flags_are_declared_and_order_the_qp():
    """``constant`` box rows are written once, at construction; ``yields_to_position`` boxes come last."""
    from dpaftg_ctrl.safety.backends import make_backend
    from dpaftg_ctrl.safety.limits.base import Limit
    from dpaftg_ctrl.safety.qp import SafetyQP
    from dpaftg_ctrl.safety.rows import Rows

    class Box(Limit):
        is_box = True

        def __init__(self, name: str, lo: float, hi: float, **flags: bool) -> None:
            self.name, self.columns, self.count, self.calls = name, slice(0, 2), 2, 0
            self.lo, self.hi = np.full(2, lo), np.full(2, hi)
            for key, value in flags.items():
                setattr(self, key, value)

        def rows(self, ctx):
            self.calls += 1
            return Rows(self.name, self.columns, self.lo, self.hi)

    assert Limit.constant is False and Limit.yields_to_position is False  # declared on the base
    later = Box("later", -0.5, 0.5, yields_to_position=True)
    fixed = Box("fixed", -1.0, 1.0, constant=True)
    varying = Box("varying", -2.0, 2.0)
    qp = SafetyQP(2, [later, fixed, varying], np.ones(2), 1e4, make_backend("osqp"))
    assert [lim.name for lim in qp.box_limits] == ["fixed", "varying", "later"]
    assert fixed.calls == 1 and varying.calls == 0
    for _ in range(3):
        problem = qp.assemble(None)
    assert fixed.calls == 1 and varying.calls == 3 and later.calls == 3
    np.testing.assert_array_equal(problem.ub, [0.5, 0.5])


def test_the_gripper_arms_floor_keeps_its_fingers_off_the_resting_sheet() -> None:
    """The simulated cell's gripper arm has no force sensor, so its workspace floor is all that stops it pressing
    the workpiece: with the gripper pointing down, its finger tips stay above the sheet at rest."""
    from dpaftg_ctrl.drivers.sim.bodies import FINGER_TIP_Z

    model = RobotModel(CELL.robot("gripper_arm").base_pose.matrix())
    model.update(HOME["gripper_arm"])
    flange = model.frame_pose("iiwa_flange")
    tcp_in_flange = flange[:3, :3].T @ (model.frame_position("gripper_tcp") - flange[:3, 3])
    tips_below_tcp = FINGER_TIP_Z - tcp_in_flange[2]
    sim = CELL.simulation
    sheet_top = sim.substrate_center[2] + sim.sheet.standoff + sim.sheet.collision_thickness
    floor = CELL.safety.workspace["gripper_arm"].min[2]
    assert tips_below_tcp > 0.0
    assert floor - tips_below_tcp > sheet_top


def test_filter_holds_the_gripper_above_its_floor_when_driven_down() -> None:
    z_min = CELL.safety.workspace["gripper_arm"].min[2]
    # drive the gripper TCP straight down at 0.3 m/s
    lowest = _lowest_when_driven("gripper_arm", "gripper_tcp", np.array([0.0, 0.0, -0.3]), axis=2, ticks=400)
    assert lowest >= z_min - 1e-3
    assert lowest <= z_min + 0.01  # it got there: the floor, not something else, stopped it
