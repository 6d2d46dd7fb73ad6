"""What the lockstep and the real-time runner share around the tick: one ``build_core`` and one episode end.

``build_core`` makes the :class:`~dpaftg_ctrl.runtime.tick.ControlCore` of a cell, a policy and a shield (the
cell's own for each part not given), with a tick recorder over the episode writer; ``end_episode`` turns the
core's state into the :class:`EpisodeResult`, closes the recording with it and starts fresh statistics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.policy import Policy
from dpaftg_ctrl.runtime.recorder import TickRecorder
from dpaftg_ctrl.runtime.shield import SafetyFilterLike, SafetyMonitorLike, shield_of
from dpaftg_ctrl.runtime.stats import TimingStats
from dpaftg_ctrl.runtime.tick import ControlCore
from dpaftg_ctrl.types import SafetyEvent

if TYPE_CHECKING:
    from dpaftg_ctrl.cell import Cell

__all__ = ["EpisodeResult", "build_core", "end_episode"]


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


def build_core(cell: Cell, policy: Policy, safety_filter: SafetyFilterLike | None = None,
               monitor: SafetyMonitorLike | None = None, *, writer: Any = None, telemetry: Any = None,
               stats: TimingStats | None = None) -> ControlCore:
    """The control core of ``cell`` running ``policy`` behind the shield (the cell's own filter and monitor
    where none is given); ``writer``: an episode writer (``recording``) its ticks are recorded to."""
    recorder = None if writer is None else TickRecorder(
        writer, list(cell.robots), list(cell.force_sensors), list(cell.grippers),
        {n: g.max_width for n, g in cell.grippers.items()}, sensors=cell.force_sensors)
    return ControlCore(cell, policy, shield_of(cell.config, safety_filter, monitor), recorder=recorder,
                       telemetry=telemetry, stats=stats)


def end_episode(core: ControlCore, dt: float, *, completed: bool, plans: int, seed: int,
                extra: dict[str, Any] | None = None, recorded: dict[str, Any] | None = None) -> EpisodeResult:
    """The episode's result from the core's state and statistics; the recording closed with its metrics
    (``recorded``: more of them); the core given fresh statistics for the next episode."""
    stats, stopped = core.stats, core.stopped
    result = EpisodeResult(
        duration=stats.ticks * dt, ticks=stats.ticks, events=list(core.events), aborted=stopped is not None,
        abort_reason="" if stopped is None else f"{stopped.kind.value}: {stopped.message}",
        stats=stats.summary(), completed=completed, plans=plans, seed=seed,
        suppressed_events=core.suppressed_events, extra=dict(extra or {}))
    if core.recorder is not None:
        core.recorder.close(metrics={"duration": result.duration, "ticks": result.ticks,
                                     "aborted": result.aborted, "abort_reason": result.abort_reason,
                                     "completed": completed, **(recorded or {}), "timing": result.stats})
    core.stats = TimingStats()
    return result
