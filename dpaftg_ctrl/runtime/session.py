"""An episode session: one simulated cell with one policy, running scored episodes in lockstep.

``dpaftg sim`` and ``collect``, the evaluation runner, the benchmarks, the Gymnasium environment and the tools
all run episodes through a :class:`SimSession`. The world's task signals end an episode when the sheet is
separated, and the paper's metrics score it (``dpaftg_ctrl.metrics``). What cannot be used -- a cell that is
not simulated, a policy or a workpiece that is refused -- raises :class:`SessionError` before anything runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dpaftg_ctrl.errors import InputError
from dpaftg_ctrl.policy import Policy

if TYPE_CHECKING:
    from dpaftg_ctrl.metrics import EpisodeRecord
    from dpaftg_ctrl.runtime.episode import EpisodeResult
    from dpaftg_ctrl.runtime.lockstep import LockstepRunner
    from dpaftg_ctrl.runtime.shield import Shield
    from dpaftg_ctrl.runtime.tick import TickInfo
    from dpaftg_ctrl.world import TaskSignalsView

__all__ = ["EpisodeOutcome", "EpisodeTrace", "SessionError", "SimSession", "parse_policy_options"]


class SessionError(InputError):
    """The session cannot be opened with what it was given (the message says which part and why)."""


@dataclass
class EpisodeOutcome:
    record: EpisodeRecord
    result: EpisodeResult
    wall_s: float
    frames: list[np.ndarray] = field(default_factory=list)


class EpisodeTrace:
    """The world's task signals at every control tick of one episode, scored by ``dpaftg_ctrl.metrics``."""

    def __init__(self, signals_of: Callable[[], TaskSignalsView], policy: Policy) -> None:
        self.signals_of = signals_of
        self.policy = policy
        self.t: list[float] = []
        self.force: list[np.ndarray] = []
        self.phase: list[int] = []

    def add(self, info: TickInfo) -> bool:
        """Record one tick; True when the sheet is separated (the episode's goal)."""
        sig = self.signals_of()
        self.t.append(info.t)
        self.force.append(np.array(sig.force_peak_vec, dtype=np.float64))
        self.phase.append(int(getattr(self.policy, "phase", -1)))
        return bool(sig.separated)

    def record(self, shape: str, seed: int, result: EpisodeResult) -> EpisodeRecord:
        """The episode's ``metrics.EpisodeRecord``."""
        from dpaftg_ctrl.metrics import EpisodeRecord

        phase_names = list(getattr(self.policy, "phase_names", []) or [])
        return EpisodeRecord(shape, seed, np.array(self.t), np.array(self.force).reshape(-1, 3),
                             np.array(self.phase), phase_names,
                             completed=bool(result.completed and not result.aborted), aborted=result.aborted,
                             abort_reason=result.abort_reason, events=list(self.signals_of().events),
                             duration=result.duration)


def parse_policy_options(items: Sequence[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` policy options (values read as YAML scalars: ``force_reaction=false`` is False)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise InputError(f"a policy option is KEY=VALUE, got '{item}'")
        out[key] = yaml.safe_load(value)
    return out


class SimSession:
    """One simulated cell with one policy; runs episodes on it (the world is rebuilt per episode's draw)."""

    def __init__(self, cell_path: str | Path, policy: str | Policy = "expert", shape: str | None = None,
                 policy_options: dict[str, Any] | None = None, *, gui: bool = False,
                 planner_latency: float | None = None, shield: Shield | None = None,
                 simulation: dict[str, Any] | None = None, overrides: Sequence[str] = ()) -> None:
        """``policy``: a registered name, a checkpoint directory, or an already built Policy (loaded once by
        the caller and shared by several sessions). ``shield``: the (safety filter, monitor) to use instead
        of the cell's (tests); ``simulation``: ``simulation`` keys to change; ``overrides``: ``--set
        KEY=VALUE`` items for the cell file. Raises ConfigError for a refused cell file, PolicyError for a
        refused policy, SessionError for the rest (all InputError)."""
        from dpaftg_ctrl.cell import Cell, CellError
        from dpaftg_ctrl.config import load_cell_config
        from dpaftg_ctrl.policy_registry import load_policy

        cfg = load_cell_config(cell_path, overrides=overrides)
        if cfg.simulation is None:
            raise SessionError(f"{cell_path}: not a simulated cell (no 'simulation' section)")
        sim = cfg.simulation
        updates: dict[str, Any] = {}
        if simulation:
            from dpaftg_ctrl.config.simulation import SimulationConfig

            try:
                checked = SimulationConfig.model_validate({**sim.model_dump(), **simulation})
            except ValueError as exc:  # pydantic's ValidationError
                raise SessionError(f"simulation: {exc}") from None
            updates = {k: getattr(checked, k) for k in simulation}
        if shape is not None:
            updates["workpiece"] = str(shape)
        if gui:
            updates["gui"] = True
        if updates:
            cfg = cfg.model_copy(update={"simulation": sim.model_copy(update=updates)})
        self.cfg = cfg
        if isinstance(policy, Policy):
            self.policy = policy
        else:  # loaded before anything is built (a name, or a checkpoint directory: its config.json names it)
            self.policy = load_policy(policy, cfg, **(policy_options or {}))  # PolicyError: refused
        try:
            self.cell = Cell.from_config(cfg)  # builds the world: a bad workpiece is refused here
        except CellError as exc:
            raise SessionError(str(exc)) from exc
        self.cell.connect()
        self.planner_latency = planner_latency
        self.shield = shield

    @property
    def shape(self) -> str:
        return self.cell.hidden_parameters().get("workpiece", self.cfg.simulation.workpiece)

    def runner(self, recorder: Any = None) -> LockstepRunner:
        """The LockstepRunner of this session's cell, policy, shield and planner latency; ``recorder``: an
        episode writer."""
        from dpaftg_ctrl.runtime.lockstep import LockstepRunner

        flt, mon = self.shield if self.shield is not None else (None, None)
        return LockstepRunner(self.cell, self.policy, safety_filter=flt, monitor=mon,
                              planner_latency=self.planner_latency, recorder=recorder)

    def trace(self) -> EpisodeTrace:
        """An empty trace of this session's next episode (what the metrics score)."""
        return EpisodeTrace(self.cell.task_signals, self.policy)

    def run(self, seed: int, max_duration: float = 40.0, recorder: Any = None, video_every: int = 0,
            video_camera: str | None = None) -> EpisodeOutcome:
        """One episode for ``seed``, scored; ``video_every``: keep every n-th frame of ``video_camera``."""
        runner = self.runner(recorder)
        trace = self.trace()
        frames: list[np.ndarray] = []
        camera = self.cell.cameras.get(video_camera) if video_camera else None

        def on_tick(info: TickInfo) -> bool:
            separated = trace.add(info)
            if camera is not None and video_every and info.index % video_every == 0:
                frame = camera.read()
                if frame is not None:
                    frames.append(frame.color)
            return separated

        t0 = time.perf_counter()
        result = runner.run_episode(max_duration, seed=seed, on_tick=on_tick)
        wall = time.perf_counter() - t0
        return EpisodeOutcome(trace.record(self.shape, seed, result), result, wall, frames)

    def close(self) -> None:
        self.cell.close()
