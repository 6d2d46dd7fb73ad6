"""``dpaftg/SheetSeparation-v0``: the simulated cell as a Gymnasium environment.

Nothing here simulates: the environment is a ``dpaftg sim`` session (``runtime.session.SimSession``: the cell from its
YAML, the PyBullet world, the cell's safety filter and monitor) whose policy is the agent. Each ``step`` is one
tick of the lockstep runtime (``runtime.lockstep.LockstepEpisode``): sense -> the agent's action as
``policy.act`` -> safety filter -> safety monitor -> command -> one control period of physics. So an agent sees
exactly what a policy sees and is shielded exactly as every policy is; ``info["shield_active"]`` says when the
filter changed its command.

An episode terminates when the sheet is separated (success) or a STOP safety event stopped the cell (an abort:
the monitor's force, joint-limit, workspace or tracking checks, a shield failure, a non-finite action); it is
truncated at ``max_duration`` simulated seconds. The reward is ``envs.reward``'s, from the paper's metrics; at the
end ``info["metrics"]`` is the episode's ``results.json`` row as ``dpaftg sim`` scores it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from dpaftg_ctrl.envs.reward import RewardWeights, terminal_reward, tick_reward
from dpaftg_ctrl.envs.spaces import CellLayout
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.types import Action, FastObservation, SlowObservation

__all__ = ["DEFAULT_CELL", "AgentPolicy", "SheetSeparationEnv"]

_REPO_CELL = Path(__file__).resolve().parents[2] / "configs" / "cells" / "sim_pair.yaml"
DEFAULT_CELL = str(_REPO_CELL) if _REPO_CELL.is_file() else "configs/cells/sim_pair.yaml"


class AgentPolicy(Policy):
    """The agent as a policy: ``act`` returns the action the environment's ``step`` was given."""

    name = "gym_agent"

    def __init__(self, layout: CellLayout) -> None:
        self.layout = layout
        self.command: np.ndarray | None = None

    @property
    def requirements(self) -> PolicyRequirements:
        return PolicyRequirements(history_steps=1)  # no slow observation is used: keep it small

    def plan(self, slow_obs: SlowObservation) -> Plan:
        return Plan.empty(slow_obs.stamp)  # nothing to plan: the agent acts every tick

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        if self.command is None:
            raise RuntimeError("no action given for this tick")
        return self.layout.action(self.command)


class SheetSeparationEnv(gym.Env):
    """The magnet-bond sheet separation task of the DPA-FTG paper on the simulated bimanual cell.

    ``shape``: a built-in workpiece (square, circle, octagon, hexagon, triangle) or a workpiece YAML;
    ``seed``: the episode seed of the first ``reset()`` without one (later ones draw from ``np_random``);
    ``cell``: the cell YAML (default the shipped ``sim_pair.yaml``), ``overrides``: its ``--set`` overrides;
    ``cameras``: camera names whose images join the observation; ``max_duration``: simulated seconds before
    truncation; ``reward``: ``RewardWeights`` fields; ``render_mode="rgb_array"`` renders ``render_camera``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, shape: str = "square", seed: int | None = None, *, cell: str | Path = DEFAULT_CELL,
                 overrides: Sequence[str] = (), cameras: Sequence[str] = (), max_duration: float = 40.0,
                 reward: RewardWeights | dict[str, Any] | None = None, render_mode: str | None = None,
                 render_camera: str = "global_left") -> None:
        from dpaftg_ctrl.config import load_cell_config
        from dpaftg_ctrl.runtime.session import SimSession

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got "
                             f"{render_mode!r}")
        if not (np.isfinite(max_duration) and max_duration > 0):
            raise ValueError(f"max_duration must be a positive number of seconds, got {max_duration}")
        cfg = load_cell_config(cell, overrides=overrides)
        if cfg.simulation is None:
            raise ValueError(f"{cell}: not a simulated cell (no 'simulation' section)")
        self.layout = CellLayout.from_config(cfg, cameras)
        if render_mode is not None and render_camera not in {c.name for c in cfg.cameras}:
            raise ValueError(f"render_camera '{render_camera}' is not a camera of cell '{cfg.name}'")
        self.observation_space = self.layout.observation_space()
        self.action_space = self.layout.action_space()
        self.weights = reward if isinstance(reward, RewardWeights) else RewardWeights.model_validate(reward or {})
        self.render_mode = render_mode
        self.render_camera = render_camera
        self.max_duration = float(max_duration)
        self.dt = 1.0 / cfg.rates.control_hz
        self.metadata = {**self.metadata, "render_fps": cfg.rates.control_hz}
        self.agent = AgentPolicy(self.layout)
        # a fixed planner latency of one tick: the (empty) plans never depend on wall time -> deterministic
        self.session = SimSession(cell, self.agent, shape, planner_latency=self.dt, overrides=overrides)
        self.runner = self.session.runner()
        self._first_seed = seed
        self._episode: Any = None
        self._trace: Any = None
        self._last_obs: dict[str, Any] | None = None

    # -- the Gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, Any], dict[str, Any]]:
        if seed is None and self._first_seed is not None:
            seed, self._first_seed = self._first_seed, None
        super().reset(seed=seed)
        self._end_episode()
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
        self.agent.command = None
        self._episode = self.runner.begin_episode(self.max_duration, episode_seed)
        self._trace = self.session.trace()
        self._seen_events = 0
        self._released = 0
        obs = self._observe()
        if obs is None:
            raise RuntimeError(f"the simulated cell gave no complete observation after reset (seed {episode_seed})")
        return obs, {"seed": episode_seed, "shape": self.session.shape}

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        episode = self._episode
        if episode is None or episode.ended:
            raise RuntimeError("the episode has ended (or never began): call reset()")
        vec = np.asarray(action, dtype=np.float64)
        if vec.shape != self.action_space.shape:
            raise ValueError(f"action: expected shape {self.action_space.shape}, got {vec.shape}")
        self.agent.command = vec
        info_tick = episode.tick(self._trace.add)
        obs = self._observe()
        if obs is None:  # a stale sensor ends the episode: report the last complete observation
            obs = {k: _copy(v) for k, v in (self._last_obs or {}).items()}
        sig = self.session.cell.task_signals()
        new_events = list(sig.events[self._seen_events:])
        self._seen_events = len(sig.events)
        released, self._released = sig.released - self._released, sig.released
        force = float(np.linalg.norm(sig.force_peak_vec))
        reward = tick_reward(self.weights, self.dt, force_norm=force, released=released, bonds=sig.bond_count,
                             task_events=new_events)
        stopped = self.runner.core.stopped
        terminated = bool(episode.completed or stopped is not None)
        truncated = bool(episode.ended and not terminated)
        info: dict[str, Any] = {
            "t": round(float(episode.now - episode.t0), 9), "released": int(sig.released),
            "bonds": int(sig.bond_count), "separated": bool(sig.separated),
            "shield_active": bool(info_tick.filter_active) if info_tick is not None else False,
            "safety_events": [f"{e.kind.value}: {e.message}" for e in (info_tick.events if info_tick else ())],
            "task_events": [e["kind"] for e in new_events],
        }
        if episode.ended:
            from dpaftg_ctrl.metrics import episode_metrics, execution_quality

            episode.settle()
            result = episode.result()
            record = self._trace.record(self.session.shape, episode.seed, result)
            reward += terminal_reward(self.weights, separated=episode.completed, aborted=stopped is not None,
                                      quality=execution_quality(record))
            if stopped is not None:
                info["abort_reason"] = result.abort_reason
            info["metrics"] = episode_metrics(record)
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        frame = self.session.cell.cameras[self.render_camera].read()
        if frame is None:
            h, w = next((c.height, c.width) for c in self.session.cfg.cameras if c.name == self.render_camera)
            return np.zeros((h, w, 3), np.uint8)
        return np.array(frame.color, dtype=np.uint8)

    def close(self) -> None:
        self._end_episode()
        session, self.session = getattr(self, "session", None), None
        if session is not None:
            session.close()

    # -- internals --------------------------------------------------------------------------------
    def _observe(self) -> dict[str, Any] | None:
        fast = self._episode.observe()
        if not isinstance(fast, FastObservation):
            return None
        images = None
        if self.layout.cameras:
            images = {}
            for name in self.layout.cameras:
                frame = self.session.cell.cameras[name].read()
                if frame is not None:
                    images[name] = frame.color
            if len(images) != len(self.layout.cameras):
                images = None
        obs = self.layout.observation(fast, images)
        self._last_obs = obs
        return {k: _copy(v) for k, v in obs.items()}

    def _end_episode(self) -> None:
        """Stop the arms of an episode left running (a reset mid-episode) and close its record."""
        episode, self._episode = self._episode, None
        if episode is not None and not episode.settled:
            episode.settle()
            episode.result()


def _copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    return np.array(value, copy=True)
