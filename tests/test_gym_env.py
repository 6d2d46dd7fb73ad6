"""``dpaftg/SheetSeparation-v0``: the simulated cell, its runtime tick and its shield as a Gymnasium environment.

Gymnasium's own checker passes; spaces follow the cell config; a random-action episode ends by abort or
timeout; a non-finite action is a policy error that stops the cell; separation terminates with the paper's
completion reward.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="the 'gymnasium' extra is not installed")
pytest.importorskip("pybullet", reason="the 'sim' extra is not installed")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from dpaftg_ctrl.config import load_cell_config  # noqa: E402
from dpaftg_ctrl.envs import SHEET_SEPARATION  # noqa: E402
from dpaftg_ctrl.envs.reward import RewardWeights, terminal_reward, tick_reward  # noqa: E402
from dpaftg_ctrl.envs.spaces import CellLayout  # noqa: E402
from dpaftg_ctrl.robot_model import RobotModel  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CELL = str(ROOT / "configs/cells/sim_pair.yaml")


@pytest.fixture(scope="module")
def env():
    e = gymnasium.make(SHEET_SEPARATION, shape="square", seed=5, cell=CELL, max_duration=1.0)
    yield e.unwrapped
    e.close()


def test_spaces_are_read_from_the_cell_config():
    cfg = load_cell_config(CELL, overrides=["safety.velocity_fraction=0.5", "grippers.gripper.max_width=0.05"])
    layout = CellLayout.from_config(cfg, cameras=["chisel_wrist"])
    dofs = [RobotModel(name=r.model).dof for r in cfg.robots]
    obs, act = layout.observation_space(), layout.action_space()
    assert obs["q"].shape == obs["qd"].shape == (sum(dofs),)
    assert obs["wrench"].shape == (6 * len(cfg.force_sensors),)
    assert obs["gripper_width"].high.tolist() == [0.05]
    cam = next(c for c in cfg.cameras if c.name == "chisel_wrist")
    assert obs["images"]["chisel_wrist"].shape == (cam.height, cam.width, 3)
    vmax = RobotModel(name=cfg.robots[0].model).limits.qd_max
    assert act.shape == (sum(dofs) + len(cfg.grippers),)
    np.testing.assert_allclose(act.high[:dofs[0]], 0.5 * vmax)
    assert act.high[-1] == 0.05 and act.low[-1] == 0.0
    with pytest.raises(ValueError, match="not in cell"):
        CellLayout.from_config(cfg, cameras=["nowhere"])


def test_gymnasium_env_checker_passes(env):
    check_env(env)


def test_a_random_action_episode_ends_by_abort_or_timeout(env):
    env.action_space.seed(0)
    obs, info = env.reset(seed=11)
    assert info["seed"] == 11 and obs in env.observation_space
    steps, total = 0, 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        total += reward
        assert obs in env.observation_space and np.isfinite(reward)
        if terminated or truncated:
            break
    assert steps <= round(1.0 * 60)
    if truncated:  # the shield kept it going to the time limit
        assert not terminated and steps == 60 and info["t"] == pytest.approx(1.0)
    else:  # a STOP: the monitor's tracking / limit checks or the shield
        assert info["abort_reason"] and info["metrics"]["outcome"] == "abort"
    assert info["metrics"]["duration_s"] > 0 and not info["metrics"]["completed"]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())


def test_a_non_finite_action_stops_the_cell_as_a_policy_error(env):
    env.reset(seed=2)
    action = np.zeros(env.action_space.shape)
    action[3] = np.nan
    _, reward, terminated, truncated, info = env.step(action)
    assert terminated and not truncated
    assert info["abort_reason"].startswith("policy_error")
    assert reward <= -RewardWeights().abort
    with pytest.raises(ValueError, match="shape"):
        env.reset(seed=2)
        env.step(np.zeros(3))


def test_separation_terminates_with_the_completion_reward(env):
    hooks = env.session.cell.context.world
    real = hooks.task_signals
    # the world's signals, reporting a separated sheet from the fifth tick on (reaching it takes ~10 s)
    ticks = {"n": 0}

    def separated_after_five():
        ticks["n"] += 1
        sig = real()
        return dataclasses.replace(sig, separated=True) if sig.t > 5 / 60 else sig

    env.session.cell.context.world = dataclasses.replace(hooks, task_signals=separated_after_five)
    try:
        env.reset(seed=4)
        for _ in range(60):
            _, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
            if terminated or truncated:
                break
    finally:
        env.session.cell.context.world = hooks
    assert terminated and not truncated and "abort_reason" not in info, str(info)
    m = info["metrics"]
    assert m["completed"] and m["outcome"] in ("success", "unsafe_completion")
    w = RewardWeights()
    assert reward == pytest.approx(tick_reward(w, env.dt, force_norm=0.0, released=0, bonds=16, task_events=[])
                                   + terminal_reward(w, separated=True, aborted=False, quality=m["quality"]),
                                   abs=0.5)
    assert reward > w.complete - 1


def test_reward_terms_follow_the_metrics_thresholds():
    w = RewardWeights()
    dt = 1 / 60
    calm = tick_reward(w, dt, force_norm=25.0, released=0, bonds=16, task_events=[])
    assert calm == pytest.approx(-dt)  # below 30 N: only the time term
    unsafe = tick_reward(w, dt, force_norm=40.0, released=0, bonds=16, task_events=[])
    assert unsafe == pytest.approx(-dt - dt)  # one unit at the unsafe threshold
    gouge = tick_reward(w, dt, force_norm=0.0, released=4, bonds=16, task_events=[{"kind": "gouge"}])
    assert gouge == pytest.approx(-dt - 1.0 + 0.25)
    assert terminal_reward(w, separated=True, aborted=False, quality=3) == 20.0
    assert terminal_reward(w, separated=True, aborted=False, quality=0) == 10.0
    assert terminal_reward(w, separated=False, aborted=True, quality=0) == -10.0
    assert terminal_reward(w, separated=False, aborted=False, quality=0) == 0.0
    with pytest.raises(ValueError):
        RewardWeights.model_validate({"time": -1})


def test_registration_is_by_import_or_module_prefix():
    spec = gymnasium.spec(SHEET_SEPARATION)
    assert spec.entry_point == "dpaftg_ctrl.envs.sheet_separation:SheetSeparationEnv"
