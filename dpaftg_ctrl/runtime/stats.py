"""Timing statistics of a run in constant memory: period jitter, overruns, the cost of each tick stage.

Each channel keeps its newest ``capacity`` values in a ring (percentiles over those) plus an all-time count
and maximum, so that a 30-minute soak does not grow.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

import numpy as np

__all__ = ["Channel", "TimingStats", "read_steal_s"]

OVERRUN_LOG = 256
STALLED_CPU_SHARE = 0.5  # an overrun whose tick had the CPU for less than this share of its wall time stalled
OVERRUN_CAUSES = ("woke_late", "stalled", "computing")


def _cause(wall_s: float, cpu_s: float, woke_late_s: float) -> str:
    """woke_late: the tick started so late that even its own cost fitting the period could not save it;
    stalled: the thread was off the CPU for over half the tick; computing: the tick's work ran too long."""
    if woke_late_s > wall_s:
        return "woke_late"
    return "stalled" if cpu_s < STALLED_CPU_SHARE * wall_s else "computing"


class Channel:
    def __init__(self, capacity: int = 1 << 16) -> None:
        self._buf = np.zeros(capacity)
        self._n = 0
        self.max = 0.0

    def add(self, value: float) -> None:
        self._buf[self._n % self._buf.shape[0]] = value
        self._n += 1
        self.max = max(self.max, value)

    @property
    def count(self) -> int:
        return self._n

    def values(self) -> np.ndarray:
        return self._buf[: min(self._n, self._buf.shape[0])]

    def summary(self, scale: float = 1.0) -> dict[str, float]:
        v = self.values()
        if v.size == 0:
            return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
        p50, p99 = np.percentile(v, [50, 99])
        return {"p50": float(p50 * scale), "p99": float(p99 * scale), "max": float(self.max * scale),
                "n": int(self._n)}


class TimingStats:
    """Named channels (seconds) of a run: tick stages, the tick total, period jitter, plan hand-over."""

    STAGES = ("inbox", "sense", "act", "filter", "monitor", "command", "record", "telemetry")

    def __init__(self, stages: Iterable[str] = STAGES, capacity: int = 1 << 16) -> None:
        self.capacity = capacity
        self.channels: dict[str, Channel] = {name: Channel(capacity) for name in stages}
        for extra in ("tick", "control", "jitter", "physics", "plan", "handover"):
            self.channels.setdefault(extra, Channel(capacity))
        self.overruns = 0
        self.ticks = 0
        # what each overrun was made of (the newest OVERRUN_LOG): whether the loop computed too long or was
        # kept off the CPU (preempted, or a virtual machine's vCPU descheduled by its host)
        self.overrun_log: list[dict[str, float]] = []
        self.steal_s: float | None = None  # the host's steal time over the run (all CPUs), where it is known

    def add_overrun(self, tick: int, wall_s: float, physics_s: float, late_s: float, woke_late_s: float = 0.0,
                    *, at_s: float = float("nan"), user_s: float = 0.0, system_s: float = 0.0,
                    page_faults: int = 0, major_faults: int = 0, preempted: int = 0) -> None:
        """One tick that ended after the next was due: when it started (``at_s``, the monotonic clock), its
        wall time, the simulated world's share (0 on hardware), how late it ended and had started, and the
        loop thread's CPU time (user, kernel), page faults and involuntary context switches within it."""
        self.overruns += 1
        if len(self.overrun_log) >= OVERRUN_LOG:
            del self.overrun_log[0]
        self.overrun_log.append({
            "tick": tick, "at_s": at_s, "wall_ms": wall_s * 1e3, "cpu_ms": (user_s + system_s) * 1e3,
            "system_ms": system_s * 1e3, "physics_ms": physics_s * 1e3, "late_ms": late_s * 1e3,
            "woke_late_ms": woke_late_s * 1e3, "page_faults": page_faults, "major_faults": major_faults,
            "preempted": preempted, "cause": _cause(wall_s, user_s + system_s, woke_late_s)})

    def add(self, name: str, seconds: float) -> None:
        ch = self.channels.get(name)
        if ch is None:
            ch = self.channels[name] = Channel(self.capacity)
        ch.add(seconds)

    def summary(self) -> dict[str, object]:
        """Figures in the units people read them in: costs in microseconds, jitter and latencies in ms."""
        out: dict[str, object] = {"ticks": self.ticks, "overruns": self.overruns}
        if self.overruns:
            causes = {c: sum(o["cause"] == c for o in self.overrun_log) for c in OVERRUN_CAUSES}
            out["overrun_causes"] = causes | {"logged": len(self.overrun_log), "worst": sorted(
                self.overrun_log, key=lambda o: -o["late_ms"])[:5], "log": list(self.overrun_log)}
        if self.steal_s is not None:
            out["steal_ms"] = self.steal_s * 1e3
        out["tick_cost_us"] = self.channels["control"].summary(1e6)
        out["tick_total_us"] = self.channels["tick"].summary(1e6)
        out["stage_cost_us"] = {name: self.channels[name].summary(1e6) for name in self.STAGES
                                if name in self.channels and self.channels[name].count}
        if "task" in self.channels and self.channels["task"].count:
            out["task_publish_us"] = self.channels["task"].summary(1e6)
        for name, key in (("jitter", "jitter_ms"), ("physics", "physics_ms"), ("plan", "plan_ms"),
                          ("handover", "handover_ms")):
            if self.channels[name].count:
                out[key] = self.channels[name].summary(1e3)
        return out


def read_steal_s() -> float | None:
    """The host's steal time so far (seconds, summed over CPUs) from /proc/stat; None where not known.

    Steal is time a virtual CPU was ready to run but its host ran something else: on a VM it explains
    deadline misses that no scheduling inside the guest can prevent."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK") if fields[0] == "cpu" and len(fields) > 8 else None
    except (OSError, ValueError, IndexError):
        return None
