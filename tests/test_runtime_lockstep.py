"""Lockstep runner: two-rate schedule, plan visibility at obs time + latency, faults, determinism, records."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_runtime_support import ClipFilter, ForceMonitor, MemoryWriter, SinePolicy, make_cell

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.runtime.lockstep import LockstepRunner
from dpaftg_ctrl.types import SafetyEventKind, Severity

DT = 1 / 60


def runner(policy=None, latency=0.05, writer=None, timeout=0.6, **kw):
    cell = make_cell(timeout=timeout, clock=SimClock())
    policy = policy or SinePolicy()
    r = LockstepRunner(cell, policy, safety_filter=kw.pop("flt", ClipFilter()), monitor=ForceMonitor(),
                       planner_latency=latency, recorder=writer, **kw)
    return cell, policy, r


def test_two_rate_schedule_and_plan_visibility() -> None:
    cell, policy, r = runner(latency=0.05)
    with cell:
        res = r.run_episode(2.0, seed=3)
    assert not res.aborted and res.ticks == 120
    assert res.plans == 10  # 5 Hz for 2 s
    stamps = [p.stamp for p in policy.plans]
    np.testing.assert_allclose(np.diff(stamps), 0.2, atol=1e-9)
    # act(None) until the first plan is visible at 0 + 0.05 s -> tick 3
    first_with_plan = next(i for i, (_, ps) in enumerate(policy.acts) if ps is not None)
    assert first_with_plan == 3
    for t, ps in policy.acts:
        if ps is not None:  # zero-order hold of the newest visible plan: obs + latency <= t
            assert ps + 0.05 <= t + 1e-9
            assert t - ps < 0.2 + 0.05 + 1e-9


def test_measured_latency_is_used_and_recorded() -> None:
    writer = MemoryWriter()
    cell, _, r = runner(latency=None, writer=writer)
    with cell:
        r.run_episode(1.0, seed=0)
    plans = writer.rows["plan"]
    assert plans and all(0 < p["latency"] < 0.1 for p in plans)
    for p in plans:  # visible at the first tick at or after obs + measured latency
        assert p["visible_t"] >= p["t"] + p["latency"] - 1e-9
        assert p["visible_t"] - (p["t"] + p["latency"]) < DT + 1e-9


def test_slow_observation_history_images_and_context() -> None:
    policy = SinePolicy(cameras=("wrist",))
    cell, _, r = runner(policy)
    with cell:
        r.run_episode(1.0, seed=0)
        reads = cell.cameras["wrist"].reads
    slow = policy.plans[-1]
    assert slow.joint_history["chisel_arm"].shape == (6, 7)
    assert slow.wrench_history["chisel_ft"].shape == (6, 6)
    np.testing.assert_allclose(np.diff(slow.history_stamps), 2 * DT, atol=1e-9)
    assert slow.history_stamps[-1] == pytest.approx(slow.stamp)
    assert slow.images["wrist"][0].color.shape == (12, 16, 3)
    assert slow.context == {"edge_xyz": [0.5, 0.0, 0.01]}
    assert reads == len(policy.plans)  # cameras are read only by the slow loop


def test_act_hz_holds_the_action_between_calls() -> None:
    policy = SinePolicy(act_hz=20.0)
    cell, _, r = runner(policy)
    with cell:
        res = r.run_episode(1.0, seed=0)
    assert len(policy.acts) == res.ticks // 3


def test_commands_are_filtered_before_they_reach_the_robots() -> None:
    class Fast(SinePolicy):
        def act(self, plan, fast_obs):
            a = super().act(plan, fast_obs)
            return type(a)({k: np.full(7, 5.0) for k in a.joint_velocities}, a.gripper)

    writer = MemoryWriter()
    cell, _, r = runner(Fast(), writer=writer)
    with cell:
        r.run_episode(0.5, seed=0)
        sent = np.array(cell.robots["chisel_arm"].commands)
    assert np.all(np.abs(sent) <= 0.8 * 1.5 + 1e-12)
    row = writer.rows["control"][-1]
    assert np.all(row["action"] == 5.0) and np.allclose(row["command"], 1.2)


@pytest.mark.parametrize("fail", ["raise", "nan"])
def test_planner_failure_holds_the_last_plan_then_stops_at_the_timeout(fail: str) -> None:
    policy = SinePolicy(fail=fail, fail_after=2)
    cell, _, r = runner(policy, timeout=0.6)
    with cell:
        res = r.run_episode(5.0, seed=0)
        stops = cell.robots["chisel_arm"].stops
    kinds = [e.kind for e in res.events]
    assert SafetyEventKind.PLANNER_ERROR in kinds
    assert res.aborted and res.events[-1].kind is SafetyEventKind.PLAN_TIMEOUT
    assert res.events[-1].severity is Severity.STOP
    # last good plan observed at 0.2 s: the stop comes at the first tick past 0.2 + 0.6
    stop_t = res.events[-1].stamp
    assert 0.8 < stop_t <= 0.8 + DT + 1e-9
    assert stops >= 1
    # zero-order hold: ticks after the failure still acted on the plan from 0.2 s
    held = [ps for t, ps in policy.acts if t > 0.45]
    assert held and all(ps == pytest.approx(0.2) for ps in held)


def test_policy_act_exception_stops_safely_without_raising() -> None:
    policy = SinePolicy(fail="act_raise", fail_after=10)
    cell, _, r = runner(policy)
    with cell:
        res = r.run_episode(2.0, seed=0)
        last_cmd = cell.robots["chisel_arm"].qd
    assert res.aborted and res.events[-1].kind is SafetyEventKind.POLICY_ERROR
    assert "act broke" in res.abort_reason
    assert res.ticks == 11
    np.testing.assert_array_equal(last_cmd, 0)


def test_filter_exception_is_a_stop_event() -> None:
    flt = ClipFilter()
    flt.fail_at = 5
    cell, _, r = runner(flt=flt)
    with cell:
        res = r.run_episode(2.0, seed=0)
    assert res.aborted and res.events[-1].kind is SafetyEventKind.SOLVER_FAILURE


def test_stale_sensor_stops_within_one_tick_after_its_limit() -> None:
    cell, _, r = runner()
    stale_limit = cell.config.safety.stale_force_s

    def freeze(info):
        if math.isclose(info.t, 0.5, abs_tol=1e-9):
            cell.stepper.frozen.add("chisel_ft")
        return False

    with cell:
        res = r.run_episode(2.0, seed=0, on_tick=freeze)
    ev = res.events[-1]
    assert res.aborted and ev.kind is SafetyEventKind.STALE_SENSOR and ev.source == "force_sensor/chisel_ft"
    # newest sample at 0.5 (frozen before the world steps on): stale once older than the limit
    last_sample = 0.5
    assert last_sample + stale_limit < ev.stamp <= last_sample + stale_limit + DT + 1e-9


def test_force_abort_from_the_monitor_stops() -> None:
    cell, _, r = runner()

    def push(info):
        if info.t > 0.3:
            cell.force_sensors["chisel_ft"].load = np.array([0.0, 0.0, 80.0, 0, 0, 0])
        return False

    with cell:
        res = r.run_episode(2.0, seed=0, on_tick=push)
    assert res.aborted and res.events[-1].kind is SafetyEventKind.FORCE_ABORT


def test_on_tick_ends_the_episode_as_completed() -> None:
    cell, _, r = runner()
    with cell:
        res = r.run_episode(5.0, seed=0, on_tick=lambda info: info.index == 29)
    assert res.completed and not res.aborted and res.ticks == 30


def test_same_seed_gives_identical_records_and_different_seed_differs() -> None:
    def record(seed: int) -> MemoryWriter:
        writer = MemoryWriter()
        cell, _, r = runner(writer=writer)
        with cell:
            r.run_episode(1.5, seed=seed)
        return writer

    a, b, c = record(7), record(7), record(8)
    for stream in ("control", "plan", "wrench/chisel_ft", "gripper/gripper"):
        assert len(a.rows[stream]) == len(b.rows[stream]) > 0
        for ra, rb in zip(a.rows[stream], b.rows[stream], strict=True):
            assert ra.keys() == rb.keys()
            for key in ra:
                np.testing.assert_array_equal(ra[key], rb[key])
    assert any(not np.array_equal(ra["command"], rc["command"])
               for ra, rc in zip(a.rows["control"], c.rows["control"], strict=True))


def test_episode_record_streams_and_attrs() -> None:
    writer = MemoryWriter()
    cell, _, r = runner(SinePolicy(cameras=("wrist",)), writer=writer)
    world = cell.stepper
    with cell:
        res = r.run_episode(1.0, seed=5)
    attrs = writer.attrs
    assert writer.closed and attrs["complete"] is True
    assert attrs["robot_order"] == ["chisel_arm", "gripper_arm"] and attrs["dofs"] == [7, 7]
    assert attrs["force_sensor_order"] == ["chisel_ft"] and attrs["camera_order"] == ["wrist"]
    assert attrs["seed"] == 5 and attrs["policy"] == "sine" and attrs["control_hz"] == 60
    assert attrs["phase_names"] == ["approach", "work"]
    assert attrs["metrics"]["ticks"] == res.ticks
    ctrl = writer.rows["control"]
    assert len(ctrl) == res.ticks
    row = ctrl[-1]
    assert row["action"].shape == (14,) and row["command"].shape == (14,) and row["q"].shape == (14,)
    assert row["wrench"].shape == (6,) and row["gripper_cmd"].shape == (1,)
    assert row["skill"] in range(4) and row["phase"] in (0, 1)
    assert len(writer.rows["camera/wrist"]) == res.plans
    assert len(writer.rows["timing"]) == res.ticks
    assert world.reset_seeds == [5]


def test_runner_refuses_to_run_without_a_shield_or_a_world() -> None:
    cell = make_cell(clock=SimClock())
    cell.context.world = None  # the world's hooks gone: nothing steps the cell
    r = LockstepRunner(cell, SinePolicy(), safety_filter=ClipFilter(), monitor=ForceMonitor())
    with pytest.raises(RuntimeError, match="needs a simulated world"):
        r.run_episode(1.0)
    with pytest.raises(ValueError, match="planner_latency"):
        LockstepRunner(cell, SinePolicy(), safety_filter=ClipFilter(), monitor=ForceMonitor(),
                       planner_latency=float("nan"))


def test_recorded_to_zarr_and_read_back_identically_for_the_same_seed(tmp_path) -> None:
    from dpaftg_ctrl.recording import EpisodeStore

    store = EpisodeStore(tmp_path / "eps.zarr", mode="w")
    for _ in range(2):
        cell, _, r = runner(SinePolicy(cameras=("wrist",)), writer=store.create_episode({}))
        with cell:
            r.run_episode(1.0, seed=11)
    names = store.episodes()
    assert len(names) == 2
    a, b = store.read(names[0]), store.read(names[1])
    assert a.attrs["complete"] and a.attrs["seed"] == 11 and a.attrs["robot_order"] == ["chisel_arm", "gripper_arm"]
    assert set(a.streams) >= {"control", "plan", "camera/wrist", "wrench/chisel_ft", "gripper/gripper", "timing"}
    for stream in ("control", "plan", "camera/wrist", "wrench/chisel_ft", "gripper/gripper"):
        for key, value in a[stream].items():
            np.testing.assert_array_equal(value, b[stream][key], err_msg=f"{stream}/{key}")
    assert a["control"]["command"].shape == (60, 14)


def test_recording_keeps_every_camera_even_when_the_policy_reads_none() -> None:
    writer = MemoryWriter()
    cell, _, r = runner(SinePolicy(cameras=()), writer=writer)
    with cell:
        res = r.run_episode(1.0, seed=0)
    assert len(writer.rows["camera/wrist"]) == res.plans
    cell, _, r = runner(SinePolicy(cameras=()), writer=MemoryWriter(), record_cameras=False)
    with cell:
        r.run_episode(1.0, seed=0)
    assert "camera/wrist" not in r.writer.rows


def test_each_episode_starts_with_the_shield_reset() -> None:
    cell, _, r = runner()
    flt, mon = r.core.shield
    with cell:
        for seed in (0, 1):
            r.run_episode(0.3, seed=seed)
    assert mon.log == ["reset", "check", "reset", "check"]
    assert flt.resets == 2
