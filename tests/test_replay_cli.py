"""``dpaftg replay``: an episode's commands through the shield, on the simulated cell and on the shield alone.

Stated bound (issue 15): the simulated expert's own episode, replayed on the simulated cell it was recorded on
(same seed, same workpiece, the same start posture), is changed by the shield by at most REPLAY_RMS_BOUND
rad/s RMS and REPLAY_MAX_BOUND rad/s at any joint and tick, and the replayed joints stay within
REPLAY_TRACKING_RAD of the recording's (measured: 0 changed ticks and 0.0034 rad over a whole 16 s square
episode; 0 changed ticks and < 1e-4 rad over the 4 s used here). The lab cell's stricter limits (half the
velocity limits, 5 rad/s^2) must show up on the same commands as active acceleration limits.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.recording import EpisodeStore
from dpaftg_ctrl.runtime.replay import ReplayPolicy, episode_commands

SIM = "configs/cells/sim_pair.yaml"
LAB = "configs/cells/lab_iiwa_pair.yaml"
REPLAY_RMS_BOUND = 0.005  # rad/s
REPLAY_MAX_BOUND = 0.05  # rad/s
REPLAY_TRACKING_RAD = 0.01


@pytest.fixture(scope="module")
def expert(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    assert main(["collect", "--cell", SIM, "--shapes", "square", "--episodes-per-shape", "1", "--max-duration", "4",
                 "--out", str(d / "expert"), "--quiet"]) == 0
    return d / "expert"


def test_replay_of_an_expert_episode_on_the_simulated_cell_stays_within_the_bound(expert, tmp_path, capsys):
    out = tmp_path / "replay.json"
    assert main(["replay", str(expert), "--episode", "0", "--cell", SIM, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "simulated cell:" in text and "shield change rms" in text and "limits active:" in text
    rep = json.loads(out.read_text())["reports"][0]
    ep = EpisodeStore(expert, mode="r").read("episode_000000")
    assert rep["mode"] == "simulated" and not rep["aborted"]
    assert rep["ticks"] == len(ep["control"]["t"])
    assert rep["change_rms"] <= REPLAY_RMS_BOUND and rep["change_max"] <= REPLAY_MAX_BOUND
    assert rep["tracking_max_rad"] is not None and rep["tracking_max_rad"] < REPLAY_TRACKING_RAD


def test_the_lab_cells_limits_are_reported_by_the_shield_alone(expert, tmp_path, capsys):
    out = tmp_path / "replay.json"
    code = main(["replay", str(expert), "--episode", "episode_000000", "--cell", LAB, "--json", str(out),
                 "--max-change", "0.001"])
    assert code == 3  # beyond the bound given
    text = capsys.readouterr().out
    assert "shield alone (kinematic)" in text and "--hardware --speed-scale" in text
    rep = json.loads(out.read_text())["reports"][0]
    assert rep["mode"] == "kinematic" and rep["changed_ticks"] > 0
    assert rep["active"].get("joint_acceleration[chisel_arm]", 0) > 0
    # the lab's velocity bound (half of the limits) and 5 rad/s^2 hold for every filtered command
    assert rep["change_rms"] > 0.001
    # at half speed the same path asks for a quarter of the accelerations: the shield changes less
    out2 = tmp_path / "slow.json"
    main(["replay", str(expert), "--episode", "0", "--cell", LAB, "--speed-scale", "0.5", "--json", str(out2)])
    slow = json.loads(out2.read_text())["reports"][0]
    assert slow["ticks"] >= 2 * rep["ticks"] - 2 and slow["change_rms"] < rep["change_rms"]


def test_hardware_needs_a_reduced_speed_and_a_real_cell(expert, capsys):
    assert main(["replay", str(expert), "--episode", "0", "--cell", LAB, "--hardware"]) == 2
    assert "--speed-scale in (0, 0.5]" in capsys.readouterr().err
    assert main(["replay", str(expert), "--episode", "0", "--cell", LAB, "--hardware", "--speed-scale", "0.8"]) == 2
    assert main(["replay", str(expert), "--episode", "0", "--cell", SIM, "--hardware", "--speed-scale", "0.2"]) == 2
    assert "simulated cell" in capsys.readouterr().err
    assert main(["replay", str(expert), "--episode", "7", "--cell", SIM]) == 2  # bad input
    assert "no complete episode '7'" in capsys.readouterr().err


def test_the_replay_policy_plays_the_same_path_slower(expert):
    from dpaftg_ctrl.types import FastObservation

    commands = episode_commands(EpisodeStore(expert, mode="r").read("episode_000000"))
    obs = FastObservation(0.0, {}, {}, {})
    full, half = ReplayPolicy(commands, 60.0, 1.0), ReplayPolicy(commands, 60.0, 0.5)
    a = [np.concatenate(list(full.act(None, obs).joint_velocities.values())) for _ in range(40)]
    b = [np.concatenate(list(half.act(None, obs).joint_velocities.values())) for _ in range(80)]
    np.testing.assert_allclose(np.sum(b, axis=0) / 60, np.sum(a, axis=0) / 60, atol=1e-12)  # same displacement
    np.testing.assert_allclose(b[2 * 7], 0.5 * a[7])
    with pytest.raises(ValueError, match="speed_scale"):
        ReplayPolicy(commands, 60.0, 1.5)
