"""Simulated lockstep: physics and the two loops stepped together, deterministic for a seed.

Control ticks at k / f_ctrl. Every ``ticks_per_plan`` ticks (when the single simulated planner is free) the
slow observation is built and ``policy.plan`` is called; its result becomes visible to the fast loop at the
first tick at or after obs time + latency, where the latency is the configured figure (deterministic) or the
measured wall time of that call (recorded with the plan). Before the first plan is visible the fast loop calls
``act(None, obs)``. The world advances through ``cell.context.resources["stepper"].advance(dt)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from dpaftg_ctrl.policy import Policy
from dpaftg_ctrl.runtime.plan_buffer import PlanBuffer, PlanSlot
from dpaftg_ctrl.runtime.planning import SlowObservationBuilder, call_planner
from dpaftg_ctrl.runtime.recorder import TickRecorder
from dpaftg_ctrl.runtime.shield import default_monitor, default_shield
from dpaftg_ctrl.runtime.stats import TimingStats
from dpaftg_ctrl.runtime.tick import ControlCore, TickInfo
from dpaftg_ctrl.types import FastObservation, SafetyEvent, SafetyEventKind, Severity

__all__ = ["EpisodeResult", "LockstepRunner", "TickInfo", "episode_attrs"]

_perf = time.perf_counter
STARTUP_TICKS = 30  # control periods of physics allowed for the first samples to arrive
STOP_SETTLE_S = 0.3  # simulated time stepped after a stop so that the arms actually brake


@dataclass
class EpisodeResult:
    """How an episode ended. ``completed``: ``on_tick`` ended it; ``aborted``: a STOP event ended it."""

    duration: float
    ticks: int
    events: list[SafetyEvent]
    aborted: bool
    abort_reason: str
    stats: dict[str, Any]
    completed: bool = False
    plans: int = 0
    seed: int = 0
    suppressed_events: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


def episode_attrs(cell: Any, policy: Policy, seed: int) -> dict[str, Any]:
    """The attributes every recorded episode carries (recording contract)."""
    cfg = cell.config
    sim = cfg.simulation
    return {
        "cell": cfg.name, "policy": getattr(policy, "name", type(policy).__name__), "seed": int(seed),
        "shape": sim.workpiece if sim is not None else "", "robot_order": list(cell.robots),
        "dofs": [r.dof for r in cell.robots.values()], "force_sensor_order": list(cell.force_sensors),
        "camera_order": list(cell.cameras), "gripper_order": list(cell.grippers),
        "control_hz": cfg.rates.control_hz, "planner_hz": cfg.rates.planner_hz,
        "hidden": cell.hidden_parameters(), "phase_names": list(getattr(policy, "phase_names", []) or []),
    }


class LockstepRunner:
    """Runs episodes of ``policy`` on a simulated ``cell`` (see the module docstring)."""

    def __init__(self, cell: Any, policy: Policy, safety_filter: Any = None, monitor: Any = None, *,
                 planner_latency: float | None = None, recorder: Any = None, telemetry: Any = None,
                 record_cameras: bool | None = None) -> None:
        """``record_cameras``: also read and record every camera of the cell at each plan (default: whenever
        ``recorder`` is given), so that demonstrations carry all views whatever the policy itself reads."""
        cfg = cell.config
        if safety_filter is None:
            safety_filter, default_mon = default_shield(cfg)
            monitor = monitor if monitor is not None else default_mon
        elif monitor is None:
            monitor = default_monitor(cfg)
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
        self.stats = TimingStats()
        self.recorder = None if recorder is None else TickRecorder(
            recorder, list(cell.robots), list(cell.force_sensors), list(cell.grippers),
            {n: g.max_width for n, g in cell.grippers.items()}, sensors=cell.force_sensors)
        self.core = ControlCore(cell, policy, safety_filter, monitor, recorder=self.recorder, telemetry=telemetry,
                                stats=self.stats)
        self.buffer = PlanBuffer()
        if record_cameras is None:
            record_cameras = recorder is not None
        self.slow = SlowObservationBuilder(self.core.history, cell.cameras, policy.requirements,
                                           cell.context.resources.get("task_context"), cfg.safety.stale_camera_s,
                                           record_cameras=tuple(cell.cameras) if record_cameras else ())

    def _stepper(self) -> Any:
        stepper = self.cell.stepper
        if stepper is None:
            raise RuntimeError(f"cell '{self.cell.name}': lockstep needs the simulated world's stepper in "
                               "cell.context.resources['stepper'] (is this a simulated cell?)")
        return stepper

    def _advance(self, stepper: Any, dt: float) -> None:
        t = _perf()
        stepper.advance(dt)
        self.stats.add("physics", _perf() - t)

    def run_episode(self, max_duration: float, seed: int = 0,
                    on_tick: Callable[[TickInfo], bool] | None = None) -> EpisodeResult:
        if not (math.isfinite(max_duration) and max_duration > 0):
            raise ValueError(f"max_duration must be a positive number of seconds, got {max_duration}")
        stepper = self._stepper()
        if not self.cell.connected:
            self.cell.connect()
        reset = self.cell.context.resources.get("episode_reset")
        if callable(reset):
            reset(seed)
        self.policy.reset(seed)
        self.buffer.clear()
        self.slow.reset()
        clock = self.cell.clock
        core = self.core
        if self.recorder is not None:
            self.recorder.attrs(**episode_attrs(self.cell, self.policy, seed))
        core.start(clock.now())
        # the first samples: step the world until every device has reported (bounded)
        for _ in range(STARTUP_TICKS):
            if isinstance(core.sense(clock.now()), FastObservation):
                break
            self._advance(stepper, self.dt)
        t0 = clock.now()
        core.start(t0)
        n_ticks = max(1, round(max_duration / self.dt))
        pending: tuple[int, PlanSlot | Any, float] | None = None  # (visible tick, plan, latency)
        next_plan_tick = 0
        plans = 0
        completed = False
        try:
            for k in range(n_ticks):
                now = t0 + k * self.dt
                t_s = _perf()
                obs = core.sense(now)
                if not isinstance(obs, FastObservation):
                    core.safe_stop(obs)
                    break
                core.record_history(obs)
                sense_cost = _perf() - t_s
                if pending is not None and k >= pending[0]:
                    vis_tick, plan, latency = pending
                    slot = self.buffer.publish(plan, t0 + vis_tick * self.dt, latency)
                    pending = None
                    if slot is not None and self.recorder is not None:
                        self.recorder.plan(plan.stamp, slot.visible_t, plan.payload, slot.skill, latency)
                if k >= next_plan_tick and pending is None:
                    pending = self._plan(now, k)
                    plans += pending is not None
                    while next_plan_tick <= k:
                        next_plan_tick += self.ticks_per_plan
                    if core.stopped is not None:
                        break
                info = core.control(k, now, obs, self.buffer.latest(), sense_cost)
                core.account(info)
                if info.stopped:
                    break
                if on_tick is not None and on_tick(info):
                    completed = True
                    break
                self._advance(stepper, self.dt)
        finally:
            self._settle(stepper)
        stopped = core.stopped
        result = EpisodeResult(
            duration=self.stats.ticks * self.dt, ticks=self.stats.ticks, events=list(core.events),
            aborted=stopped is not None,
            abort_reason="" if stopped is None else f"{stopped.kind.value}: {stopped.message}",
            stats=self.stats.summary(), completed=completed, plans=plans, seed=seed,
            suppressed_events=core.suppressed_events)
        self.stats = TimingStats()
        core.stats = self.stats
        if self.recorder is not None:
            self.recorder.close(metrics={"duration": result.duration, "ticks": result.ticks,
                                         "aborted": result.aborted, "abort_reason": result.abort_reason,
                                         "completed": completed, "plans": plans, "timing": result.stats})
        return result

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

    def _settle(self, stepper: Any) -> None:
        """Controlled stop: stop the arms and let the world run on for a moment so that they brake."""
        self.cell.stop()
        steps = max(1, round(STOP_SETTLE_S / self.dt))
        try:
            for _ in range(steps):
                self._advance(stepper, self.dt)
        except Exception as exc:  # the episode result matters more than the settling
            self.core.emit(SafetyEvent(self.cell.clock.now(), SafetyEventKind.DEVICE_FAULT, Severity.WARNING,
                                       "runtime", f"stepping the world after the stop failed: {exc}"))
