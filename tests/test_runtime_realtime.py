"""Real-time thread mode: the loop runs at 60 Hz on the wall clock with the planner on its own thread."""

from __future__ import annotations

import threading
import time

import pytest
from test_runtime_support import ClipFilter, ForceMonitor, MemoryWriter, SinePolicy, make_cell

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.runtime.realtime import RealtimeRunner
from dpaftg_ctrl.types import SafetyEventKind

DT = 1 / 60


def make_runner(policy, timeout=0.6, **kw):
    cell = make_cell(mode="thread", timeout=timeout, clock=SimClock())
    return cell, RealtimeRunner(cell, policy, ClipFilter(), ForceMonitor(), **kw)


def test_thread_mode_runs_both_loops_and_reports_timing() -> None:
    writer = MemoryWriter()
    policy = SinePolicy()
    cell, r = make_runner(policy, recorder=writer)
    with cell:
        t0 = time.perf_counter()
        res = r.run(1.0, seed=1)
        elapsed = time.perf_counter() - t0
    assert not res.aborted, res.abort_reason
    assert res.ticks == 60
    # 5 Hz on the wall clock while the planner thread lives, which includes the start-up before the first tick
    # and any stall of the machine, so the bound is the run's wall time, not its 60 ticks
    assert 3 <= res.plans <= int(elapsed * 5) + 1
    assert sum(ps is not None for _, ps in policy.acts) > 30
    stats = res.stats
    assert stats["jitter_ms"]["n"] == 60 and "p99" in stats["tick_cost_us"]
    assert set(stats["stage_cost_us"]) >= {"sense", "act", "filter", "monitor", "command"}
    assert len(writer.rows["plan"]) == res.plans and writer.attrs["mode"] == "thread"


def test_hanging_planner_holds_then_stops_at_the_timeout() -> None:
    release = threading.Event()

    class Hangs(SinePolicy):
        def plan(self, slow_obs):
            if len(self.plans) >= 1:
                release.wait(5.0)
            return super().plan(slow_obs)

    policy = Hangs()
    cell, r = make_runner(policy, timeout=0.4)
    try:
        with cell:
            res = r.run(3.0, seed=0)
    finally:
        release.set()
    ev = res.events[-1]
    assert res.aborted and ev.kind is SafetyEventKind.PLAN_TIMEOUT
    first_obs = policy.plans[0].stamp
    assert first_obs + 0.4 < ev.stamp <= first_obs + 0.4 + DT + 1e-6
    # until then the fast loop kept acting on the one plan (zero-order hold)
    assert sum(ps == first_obs for _, ps in policy.acts) >= 0.3 / DT


def test_estop_from_another_thread_stops_within_one_tick() -> None:
    cell, r = make_runner(SinePolicy())
    stamps = {}

    def on_tick(info):
        if info.index == 20:
            stamps["pressed"] = info.t
            threading.Thread(target=r.request_estop, args=("test button",)).start()
        return False

    with cell:
        res = r.run(2.0, seed=0, on_tick=on_tick)
        stops = cell.robots["chisel_arm"].stops
    ev = res.events[-1]
    assert res.aborted and ev.kind is SafetyEventKind.ESTOP and "test button" in ev.message
    assert ev.stamp - stamps["pressed"] <= 2 * DT + 1e-6  # the next tick (a thread start may cost one)
    assert stops >= 1


def test_mode_must_be_real_time() -> None:
    cell = make_cell(clock=SimClock())
    with pytest.raises(ValueError, match="thread"):
        RealtimeRunner(cell, SinePolicy(), ClipFilter(), ForceMonitor(), mode="lockstep")


def test_realtime_priority_is_taken_while_running_and_given_back(monkeypatch) -> None:
    import os
    import sys

    calls: list[tuple[int, int]] = []
    seen: dict[str, float] = {}
    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: os.SCHED_OTHER)
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, policy, param: calls.append((policy,
                                                                                          param.sched_priority)))
    cell, r = make_runner(SinePolicy(), realtime_priority=42)

    def on_tick(info):
        seen["switch"] = sys.getswitchinterval()
        return False

    before = sys.getswitchinterval()
    with cell:
        res = r.run(0.2, seed=0, on_tick=on_tick)
    assert calls[0] == (os.SCHED_FIFO, 42) and calls[-1][0] == os.SCHED_OTHER  # taken, then given back
    assert res.extra["realtime_priority"] is True
    assert seen["switch"] == pytest.approx(5e-4) and sys.getswitchinterval() == before


def test_refused_realtime_priority_runs_at_normal_priority(monkeypatch, caplog) -> None:
    import logging
    import os

    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    cell, r = make_runner(SinePolicy(), realtime_priority=42)
    with caplog.at_level(logging.INFO, logger="dpaftg_ctrl.runtime.realtime"), cell:
        res = r.run(0.3, seed=0)
    assert not res.aborted and res.ticks == 18 and res.extra["realtime_priority"] is False
    assert "normal priority" in caplog.text


def test_an_overrun_says_whether_the_loop_computed_or_was_kept_off_the_cpu() -> None:
    cell, r = make_runner(SinePolicy())

    def on_tick(info):
        if info.index == 10:
            time.sleep(0.05)  # off the CPU for three periods: a stall, not computation
        return False

    with cell:
        res = r.run(0.5, seed=0, on_tick=on_tick)
    assert not res.aborted, res.abort_reason
    stats = res.stats
    assert stats["overruns"] >= 1
    causes = stats["overrun_causes"]
    assert causes["stalled"] >= 1 and causes["logged"] == stats["overruns"]
    worst = causes["worst"][0]
    assert worst["tick"] == 10 and worst["wall_ms"] >= 50 and worst["cpu_ms"] < 25
    assert worst["late_ms"] >= 50 - 1e3 * DT


def test_overrun_log_is_bounded_and_classifies_by_cpu_share() -> None:
    from dpaftg_ctrl.runtime.stats import OVERRUN_LOG, TimingStats

    s = TimingStats()
    s.add_overrun(1, 0.030, 0.005, 0.013, 0.0001, user_s=0.020, system_s=0.008)  # computing
    s.add_overrun(2, 0.030, 0.0, 0.013, 0.0001, user_s=0.001)  # stalled
    s.add_overrun(3, 0.002, 0.0, 0.010, 0.025, user_s=0.002)  # started 25 ms late, then took 2 ms
    causes = s.summary()["overrun_causes"]
    assert causes | {"worst": None, "log": None} == {"woke_late": 1, "stalled": 1, "computing": 1, "logged": 3,
                                                   "worst": None, "log": None}
    assert causes["worst"][0]["tick"] in (1, 2) and causes["worst"][0]["late_ms"] == pytest.approx(13.0)
    assert s.overrun_log[0]["cpu_ms"] == pytest.approx(28.0) and s.overrun_log[0]["system_ms"] == pytest.approx(8.0)
    for k in range(OVERRUN_LOG + 10):
        s.add_overrun(k, 0.02, 0.0, 0.001)
    assert s.overruns == OVERRUN_LOG + 13 and len(s.overrun_log) == OVERRUN_LOG


def test_each_episode_starts_with_the_shield_reset_as_in_lockstep() -> None:
    """The monitor's tracking reference and the filter's warm start are per episode: a runner reused for a
    second episode resets both before its first tick is judged (the real-time runner did not, before)."""
    cell, r = make_runner(SinePolicy())
    flt, mon = r.core.shield
    with cell:
        for seed in (0, 1):
            res = r.run(0.2, seed=seed)
            assert not res.aborted, res.abort_reason
    assert mon.log == ["reset", "check", "reset", "check"]
    assert flt.resets == 2
