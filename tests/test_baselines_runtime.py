"""The baselines end to end on the real runtime: episodes recorded by the LockstepRunner into a zarr store
(the in-memory test cell, with a camera), trained, loaded against the same cell and run in lockstep again:
no policy or planner errors, RDP acting at 20 Hz, every command finite."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_runtime_support import ClipFilter, ForceMonitor, SinePolicy, make_cell

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.policies.baselines.config import parse_baseline_config
from dpaftg_ctrl.policies.baselines.train import train_baseline
from dpaftg_ctrl.policy_registry import policy_factory
from dpaftg_ctrl.recording import EpisodeStore
from dpaftg_ctrl.runtime.lockstep import LockstepRunner
from dpaftg_ctrl.types import SafetyEventKind

DIFF = ("diffusion: {unet_channels: [16, 32], step_embed_dim: 8, image_feature_dim: 4, force_feature_dim: 4, "
        "force_channels: 4, train_steps: 20, ddim_steps: 3, train: {epochs: 1, batch_size: 16}}")
DATA = "data: {horizon: 16, history_steps: 6, image_size: [12, 16], val_fraction: 0.0}"
CONFIGS = {
    "dp_force": f"policy: dp_force\n{DATA}\n{DIFF}",
    "rdp": f"policy: rdp\n{DATA}\ntokenizer: {{latent_dim: 4, channels: 8, decoder_hidden: 16, "
           f"train: {{epochs: 1, batch_size: 32}}}}\n{DIFF}",
    "bc": "policy: bc\ndata: {image_size: [12, 16], window_stride: 4, val_fraction: 0.0}\nimage_feature_dim: 4\n"
          "hidden: 16\ntrain: {epochs: 1, batch_size: 64}",
}


def _runner(policy, recorder=None):
    cell = make_cell(clock=SimClock())
    return cell, LockstepRunner(cell, policy, safety_filter=ClipFilter(), monitor=ForceMonitor(),
                                planner_latency=0.05, recorder=recorder)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("rt")
    store = EpisodeStore(root / "demos", mode="w")
    for seed in range(3):
        cell, runner = _runner(SinePolicy(cameras=("wrist",)), recorder=store.create_episode({}))
        with cell:
            res = runner.run_episode(2.0, seed=seed)
        assert not res.aborted
    for name, text in CONFIGS.items():
        train_baseline(parse_baseline_config(text), root / "demos", root / name, progress=False)
    return root


@pytest.mark.parametrize("name", list(CONFIGS))
def test_trained_baseline_runs_in_lockstep_on_the_cell_it_was_recorded_on(trained, name):
    policy = policy_factory(name)(make_cell().config, trained / name)
    calls = []
    act = policy.act

    def counting_act(plan, obs):
        out = act(plan, obs)
        calls.append(out)
        return out

    policy.act = counting_act
    cell, runner = _runner(policy)
    with cell:
        res = runner.run_episode(1.0, seed=7)
    kinds = {e.kind for e in res.events}
    assert SafetyEventKind.POLICY_ERROR not in kinds and SafetyEventKind.PLANNER_ERROR not in kinds, res.events
    assert res.plans >= 4
    ticks = res.ticks
    assert len(calls) == (math.ceil(ticks / 3) if name == "rdp" else ticks)  # RDP: every third 60 Hz tick
    for a in calls:
        assert all(np.all(np.isfinite(v)) for v in a.joint_velocities.values())
        assert set(a.gripper) <= {"gripper"}
