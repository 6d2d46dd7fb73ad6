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

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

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


def test_replay_against_the_emulators_reports_the_shields_change_and_active_limits(short, lab_small, tmp_path):
    out = tmp_path / "emu.json"
    # the command as a lab runs it, in a process of its own (this one holds every earlier test's objects)
    run = subprocess.run([sys.executable, "-m", "dpaftg_ctrl", "replay", str(short), "--episode", "0", "--cell",
                          str(lab_small), "--emulate", "--max-change", "0.1", "--json", str(out)],
                         check=False, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    text = run.stdout
    assert "shield alone (kinematic):" in text and "\nemulators:" in text
    kin, emu = json.loads(out.read_text())["reports"]
    assert (kin["mode"], emu["mode"]) == ("kinematic", "emulators") and not emu["aborted"], emu
    assert kin["ticks"] - 2 <= emu["ticks"] <= kin["ticks"] + 2
    # the lab's 5 rad/s^2 is met at the chisel arm's start: the shield changed commands, and said which limit
    assert emu["changed_ticks"] > 0 and emu["active"].get("joint_acceleration[chisel_arm]", 0) > 0
    assert set(emu["active"]) == set(kin["active"])
    assert "limits active: joint_acceleration[chisel_arm]" in text.split("\nemulators:")[1]
    assert abs(emu["change_rms"] - kin["change_rms"]) <= EMULATED_RMS_DELTA
    assert emu["tracking_max_rad"] is not None
    assert emu["tracking_max_rad"] <= kin["tracking_max_rad"] + EMULATED_TRACKING_RAD
    assert not any(k.startswith("STOP") for k in emu["events"]), emu["events"]


_ARMS: list = []  # the FRI emulators standing in for the arms in the --hardware test, to look at afterwards


def _emulated_arm(config, stack, workdir):
    """An FRI controller emulator in this process (its joints can be looked at), at ``initial_q``; each on an
    address of its own (127.0.0.N: a cell file refuses two arms behind one controller)."""
    from dpaftg_ctrl.drivers.fri.emulator import FriControllerEmulator
    from dpaftg_ctrl.net import free_udp_port

    port = free_udp_port()
    host = f"127.0.0.{len(_ARMS) + 1}"
    emu = FriControllerEmulator(("127.0.0.1", port), version=config.fri_version, bind=(host, 0),
                                send_period_ms=config.send_period_ms, initial_q=np.array(config.initial_q),
                                stage_cycles=3, catch_up_s=1.0)
    stack.enter_context(emu)
    _ARMS.append(emu)
    return config.model_copy(update={"bind_host": "127.0.0.1", "port": port, "controller_host": host})


@contextlib.contextmanager
def _hardware_cell(lab_small, episode_store, tmp_path, offset=0.0):
    """A cell file whose devices are emulators (the arms at the episode's first posture, + ``offset`` rad on
    the chisel arm's first joint), as a real cell's file points at the hardware."""
    from dpaftg_ctrl.cli.hw import emulated_cell
    from dpaftg_ctrl.cli.replay import _with_start
    from dpaftg_ctrl.config.cell import load_cell_config

    commands = episode_commands(EpisodeStore(episode_store, mode="r").read("episode_000000"))
    cfg = _with_start(load_cell_config(lab_small), commands)
    if offset:
        q0 = list(cfg.robots[0].initial_q)
        q0[0] += offset
        cfg = cfg.model_copy(update={"robots": (cfg.robots[0].model_copy(update={"initial_q": tuple(q0)}),
                                                *cfg.robots[1:])})
    _ARMS.clear()
    with contextlib.ExitStack() as stack:
        emu_cfg = emulated_cell(cfg, stack, tmp_path, emulators={"kuka_fri": f"{__name__}:_emulated_arm"})
        data = emu_cfg.model_dump(mode="json", exclude_none=True)
        data["runtime"]["realtime_priority"] = None  # no SCHED_FIFO for a test process
        path = tmp_path / "hardware.yaml"
        path.write_text(yaml.safe_dump(data))
        yield path, [np.array(a.q) for a in _ARMS]


def _moved(start: list) -> float:
    return max(float(np.abs(a.q - q0).max()) for a, q0 in zip(_ARMS, start, strict=True))


def test_hardware_refuses_without_moving_an_arm(short, brisk, lab_small, tmp_path, capsys):
    with _hardware_cell(lab_small, short, tmp_path) as (cell, start), pytest.MonkeyPatch.context() as monkeypatch:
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
        assert _moved(start) < 1e-9
    with _hardware_cell(lab_small, short, tmp_path, offset=0.2) as (cell, start):
        assert main(["replay", str(short), "--episode", "0", "--cell", str(cell), "--hardware", "--speed-scale",
                     "0.5", "--yes", "--max-change", "0.1"]) == 2
        err = capsys.readouterr().err
        assert "not at the episode's first posture" in err and "chisel_arm off by 0.200 rad" in err
        assert _moved(start) < 1e-9


def test_hardware_at_a_reduced_speed_plays_the_episode(short, lab_small, tmp_path, capsys):
    out = tmp_path / "hw.json"
    with _hardware_cell(lab_small, short, tmp_path) as (cell, start):
        assert main(["replay", str(short), "--episode", "0", "--cell", str(cell), "--hardware", "--speed-scale",
                     "0.5", "--yes", "--max-change", "0.1", "--json", str(out)]) == 0
        moved = _moved(start)
    text = capsys.readouterr().out
    kin, hw = json.loads(out.read_text())["reports"]
    assert (kin["mode"], hw["mode"]) == ("kinematic", "hardware") and hw["speed_scale"] == 0.5
    assert "hardware: " in text and "at speed 0.5" in text and not hw["aborted"]
    assert kin["ticks"] - 2 <= hw["ticks"] <= kin["ticks"] + 2 and kin["ticks"] >= 2 * SHORT_S * 60 - 2
    assert hw["tracking_max_rad"] <= kin["tracking_max_rad"] + EMULATED_TRACKING_RAD
    assert moved > 0.01  # the arms followed the episode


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
