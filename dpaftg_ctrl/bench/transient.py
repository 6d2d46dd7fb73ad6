"""Force transients in the simulated cell and a policy's reaction to them (``dpaftg bench reaction``).

A wrench tap (:class:`WrenchTap`) wraps the cell's F/T sensor at its reading: while armed it adds a step to
every reading (an injected transient), or holds the reading at a given value (the counterfactual of a real
transient, below); unarmed it passes every reading through untouched, and nothing of the world changes: the
physics never sees it. It replaces the sensor in ``cell.force_sensors`` for one session only, so the default
simulation is unchanged.

The reaction is measured against a counterfactual, not against the policy's own motion (a chiseling policy
changes its command every tick, so "the command changed" says nothing by itself). The lockstep runtime is
deterministic for a seed, so two runs of a seed are identical tick for tick until something differs:

- the reference run R: unperturbed; it finds the moments to perturb (contact triggers, bond releases);
- an injection run: R again with a step added to the measured wrench from trigger tick k0 on;
- a release run: R again with the measured wrench held, from the tick k0 that first sees a real bond release,
  at its last reading before the release -- the policy there does not see the release; R does.

The reaction time is the first tick k >= k0 at which the two runs' commanded joint velocities (the policy's
nominal command, before the safety shield, all arms) differ by more than a threshold, counted from k0 (0: the
very tick that first saw the transient already commands differently). Both runs must agree exactly before k0,
else the pair is reported as not deterministic and left out.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpaftg_ctrl.types import Wrench

__all__ = ["Trace", "WrenchTap", "find_releases", "find_triggers", "fixed_triggers", "overshoot", "reaction_ticks",
           "run_trace"]

EXACT = 1e-9  # rad/s: "the same command" before the transient


class WrenchTap:
    """A force sensor whose readings can be stepped (``offset``) or held (``hold``); otherwise transparent."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.offset: np.ndarray | None = None  # (6,) added to every reading while set
        self.hold: np.ndarray | None = None  # (6,) returned instead of every reading while set

    def read(self) -> Wrench | None:
        w = self._inner.read()
        if w is None or (self.offset is None and self.hold is None):
            return w
        v = self.hold if self.hold is not None else w.as_vector() + self.offset
        return Wrench.from_vector(w.stamp, v, w.frame, w.device_stamp)

    def __getattr__(self, name: str) -> Any:  # everything else is the sensor's own
        return getattr(self._inner, name)


@dataclass
class Trace:
    """One run, tick by tick: the nominal command (all arms), the chisel's physical force, what the policy
    measured, and the bond releases."""

    dt: float
    t: list[float] = field(default_factory=list)
    command: list[np.ndarray] = field(default_factory=list)
    force: list[float] = field(default_factory=list)  # |F| of the chisel contact, the tick's peak (N)
    measured: list[np.ndarray] = field(default_factory=list)  # the tapped sensor's reading (6,)
    contact: list[bool] = field(default_factory=list)  # chisel touching the sheet (for the record)
    releases: list[float] = field(default_factory=list)  # bond release times (s)
    aborted: bool = False
    abort_reason: str = ""

    @property
    def ticks(self) -> int:
        return len(self.t)

    def commands(self) -> np.ndarray:
        return np.array(self.command).reshape(self.ticks, -1)


def run_trace(session: Any, seed: int, *, max_duration: float, planner_latency: float | None, sensor: str,
              arm: Callable[[int, WrenchTap, Trace], None] | None = None,
              stop: Callable[[Trace], bool] | None = None) -> Trace:
    """One episode of ``session`` (a ``dpaftg_ctrl.runtime.session.SimSession``) with the sensor ``sensor`` tapped.

    After tick k's control, ``arm(k + 1, tap, trace)`` may set the tap for tick k + 1's reading; ``stop(trace)``
    ends the episode early."""
    from dpaftg_ctrl.runtime.lockstep import LockstepRunner

    cell = session.cell
    if sensor not in cell.force_sensors:
        raise ValueError(f"no force sensor '{sensor}' in cell '{cell.name}' ({list(cell.force_sensors)})")
    inner = cell.force_sensors[sensor]
    tap = WrenchTap(inner)
    cell.force_sensors[sensor] = tap
    signals_of = cell.task_signals
    robots = list(cell.robots)
    trace = Trace(dt=1.0 / cell.config.rates.control_hz)
    n_events = 0

    def on_tick(info: Any) -> bool:
        nonlocal n_events
        sig = signals_of()
        if info.action is None:
            return True
        trace.t.append(info.t)
        trace.command.append(np.concatenate([np.asarray(info.action.joint_velocities[r], dtype=np.float64)
                                             for r in robots]))
        trace.force.append(float(np.linalg.norm(sig.force_peak_vec)))
        trace.measured.append(info.obs.wrenches[sensor].as_vector())
        trace.contact.append(bool(sig.chisel_on_sheet))
        events = sig.events
        trace.releases += [float(e["t"]) for e in events[n_events:] if e.get("kind") == "bond_release"]
        n_events = len(events)
        if arm is not None:
            arm(trace.ticks, tap, trace)
        return bool(stop is not None and stop(trace))

    try:
        runner = LockstepRunner(cell, session.policy, planner_latency=planner_latency)
        result = runner.run_episode(max_duration, seed=seed, on_tick=on_tick)
    finally:
        cell.force_sensors[sensor] = inner
    trace.aborted, trace.abort_reason = result.aborted, result.abort_reason
    return trace


def find_triggers(trace: Trace, *, contact_n: float, settle_s: float, spacing_s: float, count: int) -> list[int]:
    """Ticks to inject at, during chiseling: at least ``settle_s`` after the chisel first pressed with
    ``contact_n`` or more (on the sheet's edge or the substrate under it: the wedge rides on both), at a tick
    where it presses so (an oscillating chisel lets go now and then); the next trigger no sooner than
    ``spacing_s`` later. The injection shows from the tick after."""
    settle = max(0, round(settle_s / trace.dt))
    spacing = max(1, round(spacing_s / trace.dt))
    out: list[int] = []
    first: int | None = None
    for k in range(trace.ticks - 1):
        if trace.force[k] < contact_n:
            continue
        if first is None:
            first = k
        if k - first >= settle and (not out or k + 1 >= out[-1] + spacing):
            out.append(k + 1)
            if len(out) >= count:
                break
    return out


def fixed_triggers(first: int, *, spacing: int, count: int, stagger: int, index: int) -> list[int]:
    """Ticks to inject at from a fixed time: seed ``index`` starts ``index * stagger`` ticks after ``first``,
    and each gap is ``spacing + stagger`` ticks, so that the injections of a run walk through the phases of a
    slower loop (RDP's 3-tick decoder, the planner's 12 ticks) instead of all landing on one."""
    start = first + index * stagger
    return [start + j * (spacing + stagger) for j in range(count)]


def find_releases(trace: Trace, *, count: int, burst_s: float = 0.1) -> list[int]:
    """The first tick to see each of the first ``count`` release bursts (releases within ``burst_s`` of the
    burst's first count as one transient: neighbouring magnets let go within milliseconds)."""
    starts: list[float] = []
    for t in sorted(trace.releases):
        if not starts or t - starts[-1] > burst_s:
            starts.append(t)
    t_arr = np.asarray(trace.t)
    out = []
    for t in starts:
        k = int(np.searchsorted(t_arr, t - 1e-9))
        if 0 < k < trace.ticks:
            out.append(k)
        if len(out) >= count:
            break
    return out


def reaction_ticks(ref: np.ndarray, run: np.ndarray, k0: int, *, threshold: float, window: int
                   ) -> tuple[int | None, bool]:
    """(ticks from ``k0`` to the first command differing by more than ``threshold``, or None within ``window``;
    whether the runs agreed exactly before ``k0``)."""
    n = min(len(ref), len(run))
    if k0 >= n:
        return None, False
    same_before = bool(k0 == 0 or np.max(np.abs(ref[:k0] - run[:k0])) <= EXACT)
    for k in range(k0, min(n, k0 + window + 1)):
        if np.max(np.abs(ref[k] - run[k])) > threshold:
            return k - k0, same_before
    return None, same_before


def overshoot(force: Sequence[float], k0: int, window: int) -> float | None:
    """Peak |F| over ticks k0 .. k0 + window minus |F| at the tick before k0 (N)."""
    if k0 < 1 or k0 >= len(force):
        return None
    return float(max(force[k0:k0 + window + 1]) - force[k0 - 1])
