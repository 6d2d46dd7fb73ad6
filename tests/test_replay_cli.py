"""``dpaftg replay``: an episode's commands through the shield, on the simulated cell and on the shield alone.

Stated bound (issue 15): the simulated expert's own episode, replayed on the simulated cell it was recorded on
(same seed, same workpiece, the same start posture), is changed by the shield by at most REPLAY_RMS_BOUND
rad/s RMS and REPLAY_MAX_BOUND rad/s at any joint and tick, and the replayed joints stay within
REPLAY_TRACKING_RAD of the recording's (measured: 0 changed ticks and 0.0034 rad over a whole 16 s square
episode; 0 changed ticks and < 1e-4 rad over the 4 s used here). The lab cell's stricter limits (half the
velocity limits, 5 rad/s^2) must show up on the same commands as active acceleration limits.

Against the device emulators (the lab cell with 64x48 images; a 1.5 s cut of the expert's episode, which
already meets the lab's acceleration limit): the shield's change and its active limits are those of the
kinematic check (the filter sees the same commands; the emulated arms' joints only differ by their lag),
within EMULATED_RMS_DELTA rad/s, and the emulated arms follow within EMULATED_TRACKING_RAD of the recording's
joints more than the kinematic integration does (measured: 91 ticks, RMS 0.0747 rad/s on both, the same limits
on the same ticks, the emulated joints 0.03-0.05 rad further off than the kinematic 0.18 rad). ``--hardware``
is checked against emulators standing in for the arms: it refuses a full speed, an arm away from the first
posture, a shield change beyond the bound and a missing confirmation without moving anything, and at
``--speed-scale 0.5`` it plays the episode.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hardware_cells import hardware_cell, moved

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.recording import EpisodeStore
from dpaftg_ctrl.runtime.replay import ReplayPolicy, episode_commands

SIM = "configs/cells/sim_pair.yaml"
LAB = "configs/cells/lab_iiwa_pair.yaml"
REPLAY_RMS_BOUND = 0.005  # rad/s
REPLAY_MAX_BOUND = 0.05  # rad/s
REPLAY_TRACKING_RAD = 0.01
EMULATED_RMS_DELTA = 0.005  # rad/s
EMULATED_TRACKING_RAD = 0.1
SHORT_S = 1.5
WATCHDOG_S = 2 / 60  # the arms' command watchdog: two control periods (KukaFriConfig.watchdog_periods)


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


def test_a_late_tick_plays_the_row_of_its_own_time(expert):
    """Ticks follow the observation's stamp: after three missed periods the fourth row plays, not the second;
    a stamp's jitter (a fraction of a period) neither repeats nor skips a row."""
    from dpaftg_ctrl.types import FastObservation

    commands = episode_commands(EpisodeStore(expert, mode="r").read("episode_000000"))
    dt = 1 / 60

    def played(stamps):
        policy = ReplayPolicy(commands, 60.0, 1.0)
        return [np.concatenate(list(policy.act(None, FastObservation(t, {}, {}, {})).joint_velocities.values()))
                for t in stamps], policy

    rows, policy = played([10.0, 10.0 + dt, 10.0 + 4 * dt + 0.004, 10.0 + 5 * dt - 0.006])
    for got, k in zip(rows, [0, 1, 4, 5], strict=True):
        np.testing.assert_array_equal(got, commands.action[k])
    assert policy.k == 6 and policy.episode_time == pytest.approx(6 * dt)
    policy.reset()
    assert policy.k == 0


def test_the_report_counts_the_control_periods_a_late_loop_skipped():
    from types import SimpleNamespace

    from dpaftg_ctrl.runtime.replay import ShieldProbe

    passthrough = SimpleNamespace(filter=lambda state, nominal: SimpleNamespace(command=nominal, active=(),
                                                                               event=None))
    dt = 1 / 60
    probe = ShieldProbe(passthrough, ["arm"], dt)
    for t in (5.0, 5.0 + dt, 5.0 + 4 * dt + 0.003, 5.0 + 5 * dt - 0.004, 5.0 + 6 * dt):
        probe.filter(SimpleNamespace(stamp=t), {"arm": np.ones(3)})
    rep = probe.report("hardware", 1.0, [3])
    assert rep.ticks == 5 and rep.skipped_ticks == 2 and rep.changed_ticks == 0
    assert rep.longest_gap_s == pytest.approx(3 * dt + 0.003)


# -- against the emulators, and the --hardware gate -----------------------------------------------------------

@pytest.fixture(scope="module")
def short(expert, tmp_path_factory):
    """The expert's episode cut to its first SHORT_S seconds (its control stream and attributes)."""
    src = EpisodeStore(expert, mode="r").read("episode_000000")
    out = tmp_path_factory.mktemp("short") / "short"
    ctrl = src["control"]
    keep = ctrl["t"] <= ctrl["t"][0] + SHORT_S
    attrs = {k: v for k, v in src.attrs.items() if k not in ("complete", "events")}
    w = EpisodeStore(out, mode="a").create_episode(attrs)
    for k in np.flatnonzero(keep):
        w.append("control", float(ctrl["t"][k]), **{f: ctrl[f][k] for f in ctrl if f != "t"})
    w.close(complete=True)
    return out


@pytest.fixture(scope="module")
def brisk(short, tmp_path_factory):
    """The short episode with its commands three times as fast: at --speed-scale 0.5 still beyond the lab's
    acceleration limit."""
    src = EpisodeStore(short, mode="r").read("episode_000000")
    out = tmp_path_factory.mktemp("brisk") / "brisk"
    ctrl = src["control"]
    w = EpisodeStore(out, mode="a").create_episode({k: v for k, v in src.attrs.items()
                                                    if k not in ("complete", "events")})
    for k in range(len(ctrl["t"])):
        row = {f: ctrl[f][k] for f in ctrl if f != "t"}
        row["action"] = 3.0 * row["action"]
        w.append("control", float(ctrl["t"][k]), **row)
    w.close(complete=True)
    return out


@pytest.fixture(scope="module")
def lab_small(tmp_path_factory) -> Path:
    pytest.importorskip("pyrealsense2")
    cfg = yaml.safe_load(Path(LAB).read_text())
    for cam in cfg["cameras"]:
        cam.update(width=64, height=48)
    # the emulators share two cores with pytest (and, in the --hardware test, its process): a pause of theirs
    # over the lab's 50 ms would stop the replay as stale, which is right on hardware but not what is tested here
    cfg["safety"].update(stale_joint_s=0.2, stale_force_s=0.2)
    path = tmp_path_factory.mktemp("cell") / "lab_small.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _play_on_time(argv: list[str], out: Path, attempts: int = 3) -> tuple[dict, dict, str]:
    """Run the replay command ``argv`` (it writes its reports to ``out``) -> (kinematic report, device report,
    output); again (up to ``attempts`` runs) while the device report shows the control loop late by more than
    the arms' watchdog: the test's premise, a host that keeps the loop's timing, did not hold (the emulators
    and the loop share two cores with the test), and the arms ramped down for lost motion an open-loop replay
    never makes up. Any other failure fails at once."""
    for _ in range(attempts):
        out.unlink(missing_ok=True)
        run = subprocess.run(argv, check=False, capture_output=True, text=True, timeout=300)
        assert out.exists(), run.stdout + run.stderr
        kin, dev = json.loads(out.read_text())["reports"]
        if dev["longest_gap_s"] <= WATCHDOG_S:
            assert run.returncode == 0, run.stdout + run.stderr
            break
    return kin, dev, run.stdout


def test_replay_against_the_emulators_reports_the_shields_change_and_active_limits(short, lab_small, tmp_path):
    out = tmp_path / "emu.json"
    # the command as a lab runs it, in a process of its own (this one holds every earlier test's objects)
    kin, emu, text = _play_on_time([sys.executable, "-m", "dpaftg_ctrl", "replay", str(short), "--episode", "0",
                                    "--cell", str(lab_small), "--emulate", "--max-change", "0.1", "--json", str(out)],
                                   out)
    assert "shield alone (kinematic):" in text and "\nemulators:" in text
    assert (kin["mode"], emu["mode"]) == ("kinematic", "emulators") and not emu["aborted"], emu
    # a late loop skips control periods (never plays them late): they count toward the episode's length
    assert kin["ticks"] - 2 <= emu["ticks"] + emu["skipped_ticks"] <= kin["ticks"] + 2
    # the lab's 5 rad/s^2 is met at the chisel arm's start: the shield changed commands, and said which limit
    assert emu["changed_ticks"] > 0 and emu["active"].get("joint_acceleration[chisel_arm]", 0) > 0
    assert set(emu["active"]) == set(kin["active"])
    assert "limits active: joint_acceleration[chisel_arm]" in text.split("\nemulators:")[1]
    assert abs(emu["change_rms"] - kin["change_rms"]) <= EMULATED_RMS_DELTA, emu
    assert emu["tracking_max_rad"] is not None
    assert emu["tracking_max_rad"] <= kin["tracking_max_rad"] + EMULATED_TRACKING_RAD, emu
    assert not any(k.startswith("STOP") for k in emu["events"]), emu["events"]


def test_hardware_refuses_without_moving_an_arm(short, brisk, lab_small, tmp_path, capsys):
    with hardware_cell(lab_small, short, tmp_path) as (cell, start), pytest.MonkeyPatch.context() as monkeypatch:
        args = ["replay", str(short), "--episode", "0", "--cell", str(cell), "--hardware"]
        assert main([*args, "--speed-scale", "1.0", "--yes"]) == 2  # full speed
        assert "--speed-scale in (0, 0.5]" in capsys.readouterr().err
        # the shield's verdict on the kinematic check: commands it must change beyond the bound never play
        assert main(["replay", str(brisk), "--episode", "0", "--cell", str(cell), "--hardware", "--speed-scale",
                     "0.5", "--yes"]) == 3
        captured = capsys.readouterr()
        assert "not moving the arms: the shield changed the commands" in captured.err
        assert "joint_acceleration[chisel_arm]" in captured.out and "hardware:" not in captured.out
        monkeypatch.setattr("sys.stdin", io.StringIO("no\n"))
        assert main([*args, "--speed-scale", "0.5", "--max-change", "0.1"]) == 2  # not confirmed
        captured = capsys.readouterr()
        assert "type 'yes'" in captured.out and "not confirmed; nothing moved" in captured.err
        assert "hardware:" not in captured.out
        assert moved(start) < 1e-9
    with hardware_cell(lab_small, short, tmp_path, offset=0.2) as (cell, start):
        assert main(["replay", str(short), "--episode", "0", "--cell", str(cell), "--hardware", "--speed-scale",
                     "0.5", "--yes", "--max-change", "0.1"]) == 2
        err = capsys.readouterr().err
        assert "not at the episode's first posture" in err and "chisel_arm off by 0.200 rad" in err
        assert moved(start) < 1e-9


def test_hardware_at_a_reduced_speed_plays_the_episode(short, lab_small, tmp_path):
    out = tmp_path / "hw.json"
    # the arms' emulators in processes of their own, the replay (and the gripper's and sensor's emulators, on an
    # in-process CAN bus) in another: as on a lab's machines
    kin, hw, text = _play_on_time([sys.executable, "tests/hardware_cells.py", str(short), str(lab_small),
                                   str(tmp_path), "--speed-scale", "0.5", "--yes", "--max-change", "0.1", "--json",
                                   str(out)], out)
    assert (kin["mode"], hw["mode"]) == ("kinematic", "hardware") and hw["speed_scale"] == 0.5
    assert "hardware: " in text and "at speed 0.5" in text and not hw["aborted"], hw
    assert kin["ticks"] - 2 <= hw["ticks"] + hw["skipped_ticks"] <= kin["ticks"] + 2
    assert kin["ticks"] >= 2 * SHORT_S * 60 - 2
    assert hw["tracking_max_rad"] <= kin["tracking_max_rad"] + EMULATED_TRACKING_RAD, hw
    assert hw["travel_rad"] > 0.01  # the arms followed the episode


def test_a_recorded_demonstration_keeps_the_grip_force_it_was_commanded_with(expert):
    from dpaftg_ctrl.config import load_cell_config
    from dpaftg_ctrl.policies.expert.expert import GRIP_FORCE

    gripper = load_cell_config(SIM).grippers[0].name
    assert EpisodeStore(expert, mode="r").read("episode_000000").attrs["gripper_force"] == {gripper: GRIP_FORCE}


def test_a_windowed_disturbance_is_recorded_and_needs_its_std(tmp_path, capsys):
    out = tmp_path / "dart"
    assert main(["collect", "--cell", SIM, "--shapes", "square", "--episodes-per-shape", "1", "--max-duration", "1",
                 "--disturbance", "0.01", "--disturbance-window", "0", "0.5", "--out", str(out), "--quiet"]) == 0
    attrs = EpisodeStore(out, mode="r").read("episode_000000").attrs
    assert attrs["command_disturbance_std"] == 0.01 and attrs["command_disturbance_window"] == [0.0, 0.5]
    assert main(["collect", "--cell", SIM, "--shapes", "square", "--episodes-per-shape", "1", "--max-duration", "1",
                 "--disturbance-window", "0", "0.5", "--out", str(tmp_path / "no"), "--quiet"]) == 2
    assert "needs --disturbance" in capsys.readouterr().err


def test_a_press_disturbance_is_recorded_with_its_direction(tmp_path):
    out = tmp_path / "press"
    assert main(["collect", "--cell", SIM, "--shapes", "square", "--episodes-per-shape", "1", "--max-duration", "1",
                 "--press", "0.003", "--out", str(out), "--quiet"]) == 0
    attrs = EpisodeStore(out, mode="r").read("episode_000000").attrs
    assert attrs["press_disturbance_std"] == 0.003 and attrs["press_disturbance_direction"] == "both"
    assert attrs["command_disturbance_std"] == 0.0
