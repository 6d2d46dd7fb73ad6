"""Real time: the 60 Hz loop paced by the wall clock, the planner on its own thread or in another process.

- ``mode="thread"``: a :class:`PlannerThread` builds the slow observation from the shared history and
  publishes each plan into the plan buffer the moment it is computed.
- ``mode="process"``: plans arrive over zenoh from ``dpaftg planner-node`` (:class:`~dpaftg_ctrl.bus.nodes.
  RemotePlans`); the loop's telemetry is what the planner node observes. With ``hold_on_plan_timeout`` (the
  control node) a plan timeout stops the arms and the loop waits; fresh plans resume it.

On a simulated cell the world is stepped by ``dt`` inside each tick (its cost is counted as physics, not as
tick cost). Period jitter is the lateness of each tick's start; an overrun is a tick that ended after the
next one was due.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import queue
import resource
import sys
import threading
import time
from collections.abc import Callable
from types import EllipsisType
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.clock import Clock, WallClock
from dpaftg_ctrl.policy import Policy
from dpaftg_ctrl.runtime.episode import EpisodeResult, build_core, end_episode
from dpaftg_ctrl.runtime.plan_buffer import PlanBuffer
from dpaftg_ctrl.runtime.planning import SlowObservationBuilder, call_planner
from dpaftg_ctrl.runtime.shield import SafetyFilterLike, SafetyMonitorLike
from dpaftg_ctrl.runtime.stats import TimingStats, read_steal_s
from dpaftg_ctrl.runtime.tick import TickInfo
from dpaftg_ctrl.scheduling import set_fifo
from dpaftg_ctrl.types import FastObservation, SafetyEvent, SafetyEventKind, Severity

if TYPE_CHECKING:
    from dpaftg_ctrl.cell import Cell
    from dpaftg_ctrl.world import Stepper

__all__ = ["PlannerThread", "RealtimeRunner"]

log = logging.getLogger(__name__)
_perf = time.perf_counter
STARTUP_TIMEOUT_S = 2.0
# While the loop runs, another Python thread (planner, telemetry publisher, a zenoh callback) may hold the GIL
# for at most this long before it is asked to hand it back (CPython's default is 5 ms: a third of a period).
SWITCH_INTERVAL_S = 0.0005


class _RealtimePriority:
    """SCHED_FIFO for the calling thread while the loop runs (Linux), restored afterwards.

    With it the 60 Hz thread preempts everything of normal priority on its core (the planner process, the
    telemetry publisher, other jobs) the moment its sleep ends; the kernel's RT throttling
    (``sched_rt_runtime_us``) still leaves the others their share should the loop ever spin.
    """

    def __init__(self, priority: int | None) -> None:
        self.priority = priority
        self.active = False
        self._old: tuple[int, Any] | None = None

    def __enter__(self) -> _RealtimePriority:
        if self.priority is None or not hasattr(os, "sched_setscheduler"):
            return self
        try:
            self._old = (os.sched_getscheduler(0), os.sched_getparam(0))
        except OSError as exc:
            log.info("control thread stays at normal priority (its scheduling is unreadable: %s)", exc)
            return self
        why = set_fifo(self.priority)
        if why is None:
            self.active = True
        else:
            log.info("control thread stays at normal priority (SCHED_FIFO %d refused: %s)", self.priority, why)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.active and self._old is not None:
            try:
                os.sched_setscheduler(0, self._old[0], self._old[1])
            except OSError as err:
                log.warning("could not restore the control thread's scheduling policy: %s", err)
        self.active = False


def _thread_usage() -> Any:
    """The calling thread's resource usage (CPU user/system time, page faults, context switches; ~0.5 us)."""
    return resource.getrusage(resource.RUSAGE_THREAD)


class PlannerThread(threading.Thread):
    """Calls ``policy.plan`` at f_plan on the newest history; plans become visible as soon as they exist.

    Events and plan records go through ``outbox`` to the control thread (the recorder is single-threaded).
    """

    def __init__(self, policy: Policy, builder: SlowObservationBuilder, buffer: PlanBuffer, clock: Clock,
                 period: float) -> None:
        super().__init__(name="dpaftg-planner", daemon=True)
        self.policy = policy
        self.builder = builder
        self.buffer = buffer
        self.clock = clock
        self.period = period
        self.outbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._halt = threading.Event()
        self.plans = 0

    def run(self) -> None:
        wall = time.perf_counter
        t_next = wall()
        while not self._halt.is_set():
            now = self.clock.now()
            try:
                slow = self.builder.build(now)
            except RuntimeError:  # no history yet
                slow = None
            if isinstance(slow, SafetyEvent):
                self.outbox.put(("event", slow))
            elif slow is not None:
                self.outbox.put(("frames", dict(self.builder.last_frames)))
                outcome = call_planner(self.policy, slow, now)
                if outcome.event is not None:
                    self.outbox.put(("event", outcome.event))
                if outcome.plan is not None and not self._halt.is_set():
                    slot = self.buffer.publish(outcome.plan, self.clock.now(), outcome.wall_s)
                    if slot is not None:
                        self.plans += 1
                        self.outbox.put(("plan", slot))
            t_next += self.period
            delay = t_next - wall()
            if delay < 0:
                t_next = wall()
            elif self._halt.wait(delay):
                return

    def stop(self) -> None:
        self._halt.set()


class RealtimeRunner:
    """Real-time two-rate loop on ``cell`` (hardware, or a simulated world stepped in real time)."""

    def __init__(self, cell: Cell, policy: Policy, safety_filter: SafetyFilterLike | None = None,
                 monitor: SafetyMonitorLike | None = None, *, mode: str | None = None, recorder: Any = None,
                 telemetry: Any = None, plan_buffer: PlanBuffer | None = None, hold_on_plan_timeout: bool = False,
                 realtime_priority: int | EllipsisType | None = ...) -> None:
        """``safety_filter``, ``monitor``: the shield's parts (the cell's own where None); ``recorder``: an
        episode writer; ``realtime_priority``: SCHED_FIFO priority of the loop thread; ``...`` (default) takes
        ``runtime.realtime_priority`` from the cell config, None runs at normal priority."""
        cfg = cell.config
        mode = mode or cfg.runtime.mode
        if mode not in ("thread", "process"):
            raise ValueError(f"RealtimeRunner runs mode 'thread' or 'process', not '{mode}'")
        self.cell = cell
        self.policy = policy
        self.mode = mode
        self.dt = 1.0 / cfg.rates.control_hz
        self.telemetry = telemetry
        self.core = build_core(cell, policy, safety_filter, monitor, writer=recorder, telemetry=telemetry)
        self.recorder = self.core.recorder
        self.buffer = plan_buffer or PlanBuffer()
        self.hold_on_plan_timeout = hold_on_plan_timeout
        self.wall = WallClock()
        self.holding = False
        self.resumes = 0
        self.realtime_priority = cfg.runtime.realtime_priority if realtime_priority is ... else realtime_priority
        self.realtime_priority_active = False
        self.inbox: Callable[[], int] | None = None  # process mode with a bus bridge: polled once per tick
        # process mode: the remote planner sees the task (a simulated cell's workpiece) through the bus
        self._task_provider = cell.task_context if mode == "process" and telemetry is not None and callable(
            getattr(telemetry, "publish_task", None)) and cell.world is not None else None
        self._task_every = max(1, round(cfg.rates.control_hz / cfg.rates.planner_hz))

    @property
    def stats(self) -> TimingStats:
        """This episode's timing statistics (the core's)."""
        return self.core.stats

    def request_estop(self, reason: str = "e-stop") -> None:
        self.core.request_estop(reason)

    def _drain(self, planner: PlannerThread | None) -> None:
        if planner is None:
            return
        while True:
            try:
                what, item = planner.outbox.get_nowait()
            except queue.Empty:
                return
            if what == "event":
                self.core.emit(item)
                if item.severity >= Severity.STOP and self.core.stopped is None:
                    self.core.safe_stop(item)
            elif what == "plan" and self.recorder is not None:
                self.recorder.plan(item.plan.stamp, item.visible_t, item.plan.payload, item.skill, item.latency)
            elif what == "frames" and self.recorder is not None:
                self.recorder.frames(item)

    def _wait_first_samples(self, stepper: Stepper | None) -> FastObservation | SafetyEvent:
        deadline = self.wall.now() + STARTUP_TIMEOUT_S
        while True:
            if stepper is not None:
                stepper.advance(self.dt)
            obs = self.core.sense(self.cell.clock.now())
            if isinstance(obs, FastObservation) or self.wall.now() > deadline:
                return obs
            self.wall.sleep_until(self.wall.now() + self.dt)

    def run(self, duration: float, seed: int = 0,
            on_tick: Callable[[TickInfo], bool] | None = None) -> EpisodeResult:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration}")
        cell, core = self.cell, self.core
        core.begin_episode(seed, mode=self.mode)
        stepper = cell.stepper
        clock = cell.clock
        version0 = self.buffer.version
        first = self._wait_first_samples(stepper)
        planner: PlannerThread | None = None
        completed = False
        if isinstance(first, SafetyEvent):
            core.safe_stop(first)
        else:
            core.start(clock.now())
            if self.mode == "thread":
                builder = SlowObservationBuilder(core.history, cell.cameras, self.policy.requirements,
                                                 cell.task_context,
                                                 cell.config.safety.stale_camera_s)
                core.record_history(first)
                planner = PlannerThread(self.policy, builder, self.buffer, clock, 1.0 / cell.config.rates.planner_hz)
                planner.start()
            switch = sys.getswitchinterval()
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            gc.collect()
            gc.freeze()  # the cell, models and solvers are long-lived: later collections skip them
            try:
                with _RealtimePriority(self.realtime_priority) as prio:
                    self.realtime_priority_active = prio.active
                    completed = self._loop(duration, stepper, planner, on_tick)
            finally:
                sys.setswitchinterval(switch)
                gc.unfreeze()
                if planner is not None:
                    planner.stop()
                    planner.join(timeout=1.0)  # a hung planner stays behind as a daemon thread
                self._drain(planner)
        cell.stop()
        return end_episode(core, self.dt, completed=completed,
                           plans=planner.plans if planner is not None else self.buffer.version - version0, seed=seed,
                           extra={"resumes": self.resumes, "realtime_priority": self.realtime_priority_active})

    def _loop(self, duration: float, stepper: Stepper | None, planner: PlannerThread | None,
              on_tick: Callable[[TickInfo], bool] | None) -> bool:
        steal0 = read_steal_s()
        try:
            return self._ticks(max(1, round(duration / self.dt)), stepper, planner, on_tick)
        finally:
            steal1 = read_steal_s()
            self.stats.steal_s = None if steal0 is None or steal1 is None else steal1 - steal0

    def _ticks(self, n_ticks: int, stepper: Stepper | None, planner: PlannerThread | None,
               on_tick: Callable[[TickInfo], bool] | None) -> bool:
        core, stats, wall, clock = self.core, self.stats, self.wall, self.cell.clock
        usage = _thread_usage
        t_due = wall.now()
        for k in range(n_ticks):
            wall.sleep_until(t_due)
            start = wall.now()
            u_start = usage()
            stats.add("jitter", start - t_due)
            physics = 0.0
            if stepper is not None:
                stepper.advance(self.dt)
                physics = wall.now() - start
                stats.add("physics", physics)
            now = clock.now()
            inbox_cost = None
            if self.inbox is not None:  # plans and e-stops that came over the bus since the last tick
                t_in = _perf()
                self.inbox()
                inbox_cost = _perf() - t_in
            obs, sense_cost = core.sense_tick(now)
            if obs is None:
                return False
            if self._task_provider is not None and k % self._task_every == 0:
                self._publish_task(now)
            self._drain(planner)
            if self.holding:
                self._hold_tick(k, now, obs)
                if not self.holding and core.stopped is not None:
                    return False
            elif core.stopped is not None:
                return False
            else:
                info = core.step(k, now, obs, self.buffer.latest(), sense_cost, inbox_cost=inbox_cost)
                if info.stopped:
                    if not (self.hold_on_plan_timeout and core.stopped is not None
                            and core.stopped.kind is SafetyEventKind.PLAN_TIMEOUT):
                        return False
                    self._enter_hold()
                if on_tick is not None and on_tick(info):
                    return True
            t_due += self.dt
            end = wall.now()
            if end > t_due:
                u_end = usage()
                stats.add_overrun(k, end - start, physics, end - t_due, start - (t_due - self.dt),
                                  at_s=_perf() - (end - start),
                                  user_s=u_end.ru_utime - u_start.ru_utime,
                                  system_s=u_end.ru_stime - u_start.ru_stime,
                                  page_faults=u_end.ru_minflt + u_end.ru_majflt - u_start.ru_minflt - u_start.ru_majflt,
                                  major_faults=u_end.ru_majflt - u_start.ru_majflt,
                                  preempted=u_end.ru_nivcsw - u_start.ru_nivcsw)
                t_due = end  # start again from now rather than firing a burst of late ticks
        return False

    def _publish_task(self, now: float) -> None:
        t0 = _perf()
        try:
            self.telemetry.publish_task(now, self._task_provider())
        except Exception as exc:  # the task view is for the planner; its failure shows as missing plans
            log.warning("task context not published: %s", exc)
        self.stats.add("task", _perf() - t0)

    # -- hold (control node waiting for the planner) -----------------------------------------------------
    def _enter_hold(self) -> None:
        self.holding = True
        self._hold_version = self.buffer.version
        if self.telemetry is not None:
            self.telemetry.holding = True
        log.warning("holding: the arms are stopped until fresh plans arrive")

    def _hold_tick(self, k: int, now: float, obs: FastObservation) -> None:
        """Arms stopped; telemetry goes on (the planner node needs it); resume on a fresh plan."""
        core = self.core
        slot = self.buffer.latest()
        if core.estop_requested:
            core.stopped = None  # the e-stop, not the plan timeout, is why the run ends
            core.safe_stop(SafetyEvent(now, SafetyEventKind.ESTOP, Severity.STOP, "bus", "e-stop while holding"))
            self.holding = False
            return
        if slot is not None and slot.version > self._hold_version and slot.age(now) <= core.plan_timeout:
            core.reset_after_stop()
            self.holding = False
            self.resumes += 1
            if self.telemetry is not None:
                self.telemetry.holding = False
            core.emit(SafetyEvent(now, SafetyEventKind.PLAN_TIMEOUT, Severity.INFO, "runtime",
                                  f"fresh plan (version {slot.version}): control resumed"))
            return
        if self.telemetry is not None:
            zero = {name: core._prev_cmd[name] * 0 for name in core.dofs}
            self.telemetry.publish_tick(TickInfo(k, now, obs, None, zero, slot, (), True, False, {}))
