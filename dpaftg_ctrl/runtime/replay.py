"""Replaying a stored episode's commands through the shield (``dpaftg replay``), before any arm moves.

:class:`ReplayPolicy` plays an episode's nominal joint-velocity commands (its ``control/action`` rows, what the
policy or the demonstration asked for, before any filter) and gripper widths open loop, tick by tick; at a
``speed_scale`` s < 1 the same path is played slower (episode time advances s * dt a control period, the
velocities are scaled by s; a period the loop missed is skipped, not played late). :class:`ShieldProbe` wraps
the cell's safety filter and keeps, for every tick, how far the
filtered command is from the nominal one and which limits were active. :func:`kinematic_replay` runs the
filter alone on a joint state integrated from its own commands (no devices: the check a real cell gets before
``--hardware``); the runners (lockstep on a simulated cell, thread mode on the emulators or the hardware) are
driven by the command (dpaftg_ctrl.cli.replay).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.types import Action, FastObservation, GripperCommand, SlowObservation

__all__ = ["ReplayPolicy", "ReplayReport", "ShieldProbe", "episode_commands", "kinematic_replay"]

CHANGED = 1e-6  # rad/s: a command the filter moved by more than this counts as changed


@dataclass
class EpisodeCommands:
    """An episode's control stream as the replay needs it."""

    t: np.ndarray  # (n,) from 0
    robots: list[str]
    dofs: list[int]
    action: np.ndarray  # (n, sum dofs) nominal joint velocities
    q: np.ndarray  # (n, sum dofs) measured joints (the start posture, and the path to compare with)
    wrench: np.ndarray  # (n, 6 * sensors)
    grippers: list[str]
    gripper_width: np.ndarray  # (n, grippers)
    control_hz: float

    def split(self, row: np.ndarray) -> dict[str, np.ndarray]:
        out, col = {}, 0
        for name, dof in zip(self.robots, self.dofs, strict=True):
            out[name] = row[col:col + dof]
            col += dof
        return out

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0


def episode_commands(episode: Any) -> EpisodeCommands:
    ctrl = episode["control"]
    a = episode.attrs
    t = np.asarray(ctrl["t"], dtype=np.float64)
    return EpisodeCommands(t - t[0], list(a["robot_order"]), [int(d) for d in a["dofs"]],
                           np.asarray(ctrl["action"], dtype=np.float64), np.asarray(ctrl["q"], dtype=np.float64),
                           np.asarray(ctrl["wrench"], dtype=np.float64), list(a.get("gripper_order", [])),
                           np.asarray(ctrl["gripper_cmd"], dtype=np.float64), float(a["control_hz"]))


class ReplayPolicy(Policy):
    """The episode's nominal commands, open loop (see the module docstring)."""

    name = "replay"

    def __init__(self, commands: EpisodeCommands, control_hz: float, speed_scale: float = 1.0) -> None:
        if not 0.0 < speed_scale <= 1.0:
            raise ValueError(f"speed_scale must be in (0, 1], got {speed_scale}")
        self.c = commands
        self.dt = 1.0 / control_hz
        self.s = float(speed_scale)
        self.k = 0  # the next tick to play
        self._t0: float | None = None  # the first tick's stamp

    @property
    def requirements(self) -> PolicyRequirements:
        return PolicyRequirements(history_steps=1)

    @property
    def episode_time(self) -> float:
        return self.k * self.dt * self.s

    @property
    def finished(self) -> bool:
        return self.episode_time > self.c.duration + 1e-9

    def reset(self, seed: int | None = None) -> None:
        self.k = 0
        self._t0 = None

    def plan(self, slow_obs: SlowObservation) -> Plan:
        return Plan.empty(slow_obs.stamp)

    def row(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """The nominal command (scaled) and gripper widths at episode time ``tau`` (zero after the end)."""
        c = self.c
        if tau > c.duration + 1e-9:
            return np.zeros(c.action.shape[1]), c.gripper_width[-1]
        i = min(int(np.searchsorted(c.t, tau + 1e-9, side="right")) - 1, len(c.t) - 1)
        return self.s * c.action[max(i, 0)], c.gripper_width[max(i, 0)]

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        # The tick follows the cell's clock: after a late loop (control periods with no tick, while each arm's
        # integrator held the last command) it plays the row of its own time. Counting ticks instead would
        # replay the held periods again and the arms would run ahead of the recording by the held motion.
        # Rounded to whole periods, so a tick's jitter never repeats or skips a row.
        if self._t0 is None:
            self._t0 = float(fast_obs.stamp) - self.k * self.dt
        self.k = max(self.k, round((float(fast_obs.stamp) - self._t0) / self.dt))
        cmd, width = self.row(self.episode_time)
        self.k += 1
        return Action(self.c.split(cmd), {g: GripperCommand(float(w)) for g, w in zip(self.c.grippers, width,
                                                                                       strict=True)})


@dataclass
class ReplayReport:
    mode: str
    speed_scale: float
    ticks: int = 0
    changed_ticks: int = 0
    change_rms: float = 0.0  # rad/s over every joint of every tick
    change_max: float = 0.0  # rad/s
    change_max_at: dict[str, Any] = field(default_factory=dict)  # robot, joint, t
    relative_change: float = 0.0  # |filtered - nominal| / |nominal| over the whole episode (Frobenius)
    active: dict[str, int] = field(default_factory=dict)  # limit name -> ticks it was active
    events: dict[str, int] = field(default_factory=dict)
    aborted: bool = False
    abort_reason: str = ""
    tracking_max_rad: float | None = None  # replayed joints against the recording's, at the same episode time
    travel_rad: float | None = None  # the largest joint travel of the replayed path from its first posture
    skipped_ticks: int = 0  # control periods the clock passed with no tick (a late loop; 0 in lockstep)
    longest_gap_s: float = 0.0  # the longest time between two ticks

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class ShieldProbe:
    """A safety filter that reports: the wrapped filter's result, plus per tick the change and active limits."""

    def __init__(self, inner: Any, robots: list[str], period_s: float) -> None:
        self.inner = inner
        self.robots = robots
        self.period_s = float(period_s)
        self.t: list[float] = []
        self.nominal: list[np.ndarray] = []
        self.command: list[np.ndarray] = []
        self.active: Counter[str] = Counter()
        self.events: Counter[str] = Counter()

    def __getattr__(self, name: str) -> Any:  # state_type, brake, reset, ... of the wrapped filter
        return getattr(self.inner, name)

    def filter(self, state: Any, nominal: Mapping[str, np.ndarray]) -> Any:
        result = self.inner.filter(state, nominal=nominal)
        self.t.append(float(state.stamp))
        self.nominal.append(np.concatenate([np.asarray(nominal[r], dtype=np.float64) for r in self.robots]))
        self.command.append(np.concatenate([np.asarray(result.command[r], dtype=np.float64) for r in self.robots]))
        for name in result.active:
            self.active[name] += 1
        ev = result.event
        if ev is not None:
            self.events[f"{ev.kind.value}: {ev.message}"[:120]] += 1
        return result

    def report(self, mode: str, speed_scale: float, dofs: list[int]) -> ReplayReport:
        rep = ReplayReport(mode, speed_scale, ticks=len(self.t), active=dict(self.active.most_common()),
                           events=dict(self.events.most_common()))
        if not self.t:
            return rep
        if len(self.t) > 1:  # periods on the clock from the first tick to the last, less the ticks played
            rep.skipped_ticks = max(0, round((self.t[-1] - self.t[0]) / self.period_s) + 1 - len(self.t))
            rep.longest_gap_s = float(np.diff(self.t).max())
        nom, cmd = np.stack(self.nominal), np.stack(self.command)
        diff = cmd - nom
        rep.changed_ticks = int(np.count_nonzero(np.abs(diff).max(axis=1) > CHANGED))
        rep.change_rms = float(np.sqrt(np.mean(diff ** 2)))
        rep.change_max = float(np.abs(diff).max())
        k, j = np.unravel_index(int(np.argmax(np.abs(diff))), diff.shape)
        starts = np.cumsum([0, *dofs])
        r = int(np.searchsorted(starts, j, side="right") - 1)
        rep.change_max_at = {"robot": self.robots[r], "joint": int(j - starts[r] + 1),
                             "t": round(self.t[k] - self.t[0], 4)}
        norm = float(np.linalg.norm(nom))
        rep.relative_change = float(np.linalg.norm(diff) / norm) if norm > 0 else 0.0
        return rep


def kinematic_replay(cfg: Any, commands: EpisodeCommands, speed_scale: float = 1.0) -> tuple[ReplayReport, Any]:
    """The cell's safety filter alone, on joints integrated from its own commands from the episode's first
    posture (wrenches: the episode's own F/T column). Returns the report and the probe."""
    from dpaftg_ctrl.runtime.shield import default_shield
    from dpaftg_ctrl.types import Wrench

    flt = default_shield(cfg).filter
    probe = ShieldProbe(flt, commands.robots, 1.0 / cfg.rates.control_hz)
    policy = ReplayPolicy(commands, cfg.rates.control_hz, speed_scale)
    state_type = flt.state_type
    dt = 1.0 / cfg.rates.control_hz
    sensors = [s.name for s in cfg.force_sensors]
    q = commands.split(commands.q[0].copy())
    prev = {r: np.zeros(d) for r, d in zip(commands.robots, commands.dofs, strict=True)}
    n = math.floor(commands.duration / (dt * speed_scale) + 1e-9) + 1
    q_path = []
    for k in range(n):
        tau = policy.episode_time
        i = min(int(np.searchsorted(commands.t, tau + 1e-9, side="right")) - 1, len(commands.t) - 1)
        wrenches = {}
        if commands.wrench.shape[1] >= 6 * len(sensors):
            for m, s in enumerate(sensors):
                v = commands.wrench[max(i, 0), 6 * m:6 * m + 6]
                wrenches[s] = Wrench(k * dt, v[:3], v[3:], frame=s)
        nominal, _ = policy.row(tau)
        policy.k += 1
        result = probe.filter(state_type(stamp=k * dt, q=q, qd_prev=prev, wrenches=wrenches),
                              nominal=commands.split(nominal))
        prev = {r: np.asarray(result.command[r], dtype=np.float64) for r in commands.robots}
        q = {r: q[r] + dt * prev[r] for r in commands.robots}
        q_path.append((policy.episode_time, np.concatenate([q[r] for r in commands.robots])))
    rep = probe.report("kinematic", speed_scale, commands.dofs)
    rep.tracking_max_rad = tracking_error(commands, q_path)
    return rep, probe


def tracking_error(commands: EpisodeCommands, path: list[tuple[float, np.ndarray]]) -> float | None:
    """Largest joint deviation of a replayed path [(episode time, q)] from the recording's measured joints."""
    if not path:
        return None
    tau = np.array([p[0] for p in path])
    q = np.stack([p[1] for p in path])
    keep = tau <= commands.duration
    ref = np.column_stack([np.interp(tau[keep], commands.t, commands.q[:, j]) for j in range(q.shape[1])])
    return float(np.abs(q[keep] - ref).max()) if keep.any() else None
