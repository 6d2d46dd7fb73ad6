"""Simulated lockstep: physics and the two loops stepped together, deterministic for a seed.

Control ticks at k / f_ctrl. Every ``ticks_per_plan`` ticks (when the single simulated planner is free) the
slow observation is built and ``policy.plan`` is called; its result becomes visible to the fast loop at the
first tick at or after obs time + latency, where the latency is the configured figure (deterministic) or the
measured wall time of that call (recorded with the plan). Before the first plan is visible the fast loop calls
``act(None, obs)``. The world advances through the cell's stepper (``cell.stepper.advance(dt)``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.policy import Policy
from dpaftg_ctrl.runtime.episode import EpisodeResult, build_core, end_episode
from dpaftg_ctrl.runtime.plan_buffer import PlanBuffer, PlanSlot
from dpaftg_ctrl.runtime.planning import SlowObservationBuilder, call_planner
from dpaftg_ctrl.runtime.shield import SafetyFilterLike, SafetyMonitorLike
from dpaftg_ctrl.runtime.stats import TimingStats
from dpaftg_ctrl.runtime.tick import TickInfo, episode_attrs
from dpaftg_ctrl.types import FastObservation, SafetyEvent, SafetyEventKind, Severity

if TYPE_CHECKING:
    from dpaftg_ctrl.cell import Cell
    from dpaftg_ctrl.world import Stepper

__all__ = ["EpisodeResult", "LockstepEpisode", "LockstepRunner", "TickInfo", "episode_attrs"]

_perf = time.perf_counter
STARTUP_TICKS = 30  # control periods of physics allowed for the first samples to arrive
STOP_SETTLE_S = 0.3  # simulated time stepped after a stop so that the arms actually brake


class LockstepRunner:
    """Runs episodes of ``policy`` on a simulated ``cell`` (see the module docstring)."""

    def __init__(self, cell: Cell, policy: Policy, safety_filter: SafetyFilterLike | None = None,
                 monitor: SafetyMonitorLike | None = None, *, planner_latency: float | None = None,
                 recorder: Any = None, telemetry: Any = None, record_cameras: bool | None = None) -> None:
        """``safety_filter``, ``monitor``: the shield's parts (the cell's own where None); ``recorder``: an
        episode writer; ``record_cameras``: also read and record every camera of the cell at each plan
        (default: whenever ``recorder`` is given), so that demonstrations carry all views whatever the policy
        itself reads."""
        cfg = cell.config
        if planner_latency is None:
            planner_latency = cfg.runtime.planner_latency
        if planner_latency is not None and not (math.isfinite(planner_latency) and planner_latency > 0):
            raise ValueError(f"planner_latency must be a positive number of seconds, got {planner_latency}")
        self.cell = cell
        self.policy = policy
        self.planner_latency = planner_latency
        self.writer = recorder
        self.dt = 1.0 / cfg.rates.control_hz
        self.ticks_per_plan = cfg.rates.ticks_per_plan
        self.core = build_core(cell, policy, safety_filter, monitor, writer=recorder, telemetry=telemetry)
        self.recorder = self.core.recorder
        self.buffer = PlanBuffer()
        if record_cameras is None:
            record_cameras = recorder is not None
        self.slow = SlowObservationBuilder(self.core.history, cell.cameras, policy.requirements,
                                           cell.task_context, cfg.safety.stale_camera_s,
                                           record_cameras=tuple(cell.cameras) if record_cameras else ())

    @property
    def stats(self) -> TimingStats:
        """This episode's timing statistics (the core's)."""
        return self.core.stats

    def _stepper(self) -> Stepper:
        stepper = self.cell.stepper
        if stepper is None:
            raise RuntimeError(f"cell '{self.cell.name}': lockstep needs a simulated world to step (is this a "
                               "simulated cell?)")
        return stepper

    def _advance(self, stepper: Stepper, dt: float) -> None:
        t = _perf()
        stepper.advance(dt)
        self.stats.add("physics", _perf() - t)

    def run_episode(self, max_duration: float, seed: int = 0,
                    on_tick: Callable[[TickInfo], bool] | None = None) -> EpisodeResult:
        episode = self.begin_episode(max_duration, seed)
        try:
            while not episode.ended:
                episode.tick(on_tick)
        finally:
            episode.settle()
        return episode.result()

    def begin_episode(self, max_duration: float, seed: int = 0) -> LockstepEpisode:
        """Reset the world and the policy for ``seed`` and return the episode, ready for its first tick. The
        caller drives it (``tick`` until ``ended``, then ``settle`` and ``result``); ``run_episode`` does all
        of that, an agent-facing wrapper (the Gymnasium environment) one tick per step."""
        return LockstepEpisode(self, max_duration, seed)

    def _plan(self, now: float, k: int) -> tuple[int, Any, float] | None:
        """Call the planner on the observation at tick ``k``; the plan and the tick it becomes visible at."""
        slow = self.slow.build(now)
        if isinstance(slow, SafetyEvent):
            self.core.safe_stop(slow)
            return None
        if self.recorder is not None:
            self.recorder.frames(self.slow.last_frames)
        outcome = call_planner(self.policy, slow, now)
        self.stats.add("plan", outcome.wall_s)
        if outcome.event is not None:
            self.core.emit(outcome.event)
        if outcome.plan is None:
            return None
        latency = self.planner_latency if self.planner_latency is not None else outcome.wall_s
        visible = k + max(1, math.ceil(latency / self.dt - 1e-9))
        return visible, outcome.plan, latency

    def _settle(self, stepper: Stepper) -> None:
        """Controlled stop: stop the arms and let the world run on for a moment so that they brake."""
        self.cell.stop()
        steps = max(1, round(STOP_SETTLE_S / self.dt))
        try:
            for _ in range(steps):
                self._advance(stepper, self.dt)
        except Exception as exc:  # the episode result matters more than the settling
            self.core.emit(SafetyEvent(self.cell.clock.now(), SafetyEventKind.DEVICE_FAULT, Severity.WARNING,
                                       "runtime", f"stepping the world after the stop failed: {exc}"))


class LockstepEpisode:
    """One episode of a :class:`LockstepRunner`, a control tick at a time (see ``begin_episode``).

    A tick is: sense -> publish the plan due -> call the planner when due -> act, filter, monitor, command ->
    ``on_tick`` -> one control period of physics. The episode ends when a STOP event stopped the cell
    (``aborted``), ``on_tick`` returned True (``completed``) or ``max_duration`` ran out.
    """

    def __init__(self, runner: LockstepRunner, max_duration: float, seed: int) -> None:
        if not (math.isfinite(max_duration) and max_duration > 0):
            raise ValueError(f"max_duration must be a positive number of seconds, got {max_duration}")
        self.runner = runner
        self.seed = seed
        self.stepper = runner._stepper()
        cell, core = runner.cell, runner.core
        runner.buffer.clear()
        runner.slow.reset()
        core.begin_episode(seed)
        clock = cell.clock
        # the first samples: step the world until every device has reported (bounded)
        for _ in range(STARTUP_TICKS):
            if isinstance(core.sense(clock.now()), FastObservation):
                break
            runner._advance(self.stepper, runner.dt)
        self.t0 = clock.now()
        core.start(self.t0)
        self.n_ticks = max(1, round(max_duration / runner.dt))
        self.k = 0  # the next tick
        self._pending: tuple[int, PlanSlot | Any, float] | None = None  # (visible tick, plan, latency)
        self._next_plan_tick = 0
        self.plans = 0
        self.completed = False
        self.ended = False
        self._settled = False

    @property
    def settled(self) -> bool:
        """Whether the arms were stopped and left to brake (``settle``)."""
        return self._settled

    @property
    def now(self) -> float:
        """The cell time of the next tick."""
        return self.t0 + self.k * self.runner.dt

    def observe(self) -> FastObservation | SafetyEvent:
        """What the next tick will sense (reads the devices; changes nothing)."""
        return self.runner.core.sense(self.now)

    def tick(self, on_tick: Callable[[TickInfo], bool] | None = None) -> TickInfo | None:
        """Run the next control tick and, unless the episode ended in it, one period of physics. Returns the
        tick's info, or None when it ended before control (a stale sensor, a failed slow observation)."""
        if self.ended:
            raise RuntimeError("the episode has ended")
        runner, core = self.runner, self.runner.core
        k, now = self.k, self.now
        self.k += 1
        obs, sense_cost = core.sense_tick(now)
        if obs is None:
            self.ended = True
            return None
        pending = self._pending
        if pending is not None and k >= pending[0]:
            vis_tick, plan, latency = pending
            slot = runner.buffer.publish(plan, self.t0 + vis_tick * runner.dt, latency)
            self._pending = None
            if slot is not None and runner.recorder is not None:
                runner.recorder.plan(plan.stamp, slot.visible_t, plan.payload, slot.skill, latency)
        if k >= self._next_plan_tick and self._pending is None:
            self._pending = runner._plan(now, k)
            self.plans += self._pending is not None
            while self._next_plan_tick <= k:
                self._next_plan_tick += runner.ticks_per_plan
            if core.stopped is not None:
                self.ended = True
                return None
        info = core.step(k, now, obs, runner.buffer.latest(), sense_cost)
        if info.stopped:
            self.ended = True
            return info
        if on_tick is not None and on_tick(info):
            self.completed = True
            self.ended = True
            return info
        runner._advance(self.stepper, runner.dt)
        if self.k >= self.n_ticks:
            self.ended = True
        return info

    def settle(self) -> None:
        """Stop the arms and let them brake (once; ``result`` does it too if not done)."""
        if not self._settled:
            self._settled = True
            self.ended = True
            self.runner._settle(self.stepper)

    def result(self) -> EpisodeResult:
        """How the episode ended; closes its recording. Call once, after ``settle``."""
        self.settle()
        return end_episode(self.runner.core, self.runner.dt, completed=self.completed, plans=self.plans,
                           seed=self.seed, recorded={"plans": self.plans})
