"""``dpaftg record`` against the device emulators: hand-guided arms (FRI monitoring only), every stream native.

The cell is the lab cell with 64x48 camera images (the emulated RealSense clips are made at the configured
size; full-size frames would only slow the test). Rates are not asserted against their nominal values (the
emulators share this machine's cores): each stream is checked against what its device delivered, by the
device's own counters, and FRI's samples by the controller's own time stamps (`dpaftg data info` prints the
rates).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.recording import EpisodeStore

LAB = Path(__file__).resolve().parents[1] / "configs" / "cells" / "lab_iiwa_pair.yaml"
BUTTON = 0x7E0
STREAMS = ["camera/chisel_wrist", "camera/global_left", "camera/global_right", "camera/gripper_wrist", "control",
           "gripper/gripper", "joints/chisel_arm", "joints/gripper_arm", "wrench/chisel_ft"]


@pytest.fixture(scope="module")
def cell(tmp_path_factory) -> Path:
    pytest.importorskip("pyrealsense2")
    cfg = yaml.safe_load(LAB.read_text())
    for cam in cfg["cameras"]:
        cam.update(width=64, height=48)
    path = tmp_path_factory.mktemp("cell") / "lab_small.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _wait(cond, timeout: float = 60.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _episodes(store: Path) -> list[str]:
    if not (store / "zarr.json").is_file():
        return []
    with warnings.catch_warnings():  # a chunk being written ("*.partial") is no node of the hierarchy yet
        warnings.simplefilter("ignore")
        return EpisodeStore(store, mode="r").episodes(include_incomplete=True)


def _recording(store: Path, name: str) -> bool:
    """The episode exists and its recorder has started (``status: recording`` is set once it polls)."""
    if name not in _episodes(store):
        return False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return EpisodeStore(store, mode="r").read(name).attrs.get("status") in ("recording", "complete")


def _press(channel: str) -> None:
    import can

    with can.Bus(interface="virtual", channel=channel) as bus:
        bus.send(can.Message(arbitration_id=BUTTON, data=[1], is_extended_id=False))
        time.sleep(0.05)
        bus.send(can.Message(arbitration_id=BUTTON, data=[0], is_extended_id=False))


def test_a_button_started_episode_is_complete_with_every_stream_native(cell, tmp_path, capsys):
    store = tmp_path / "store"

    def operator() -> None:  # presses the gripper's button once the recorder is ready, again 1.5 s into the episode
        _wait((store / "zarr.json").is_file, what="the recorder")
        time.sleep(0.3)
        _press("dpaftg-emulated-gripper")
        _wait(lambda: _recording(store, "episode_000000"), what="the episode")
        time.sleep(1.5)
        _press("dpaftg-emulated-gripper")

    presser = threading.Thread(target=operator, daemon=True)
    presser.start()
    rc = main(["record", "--cell", str(cell), "--emulate", "--out", str(store), "--button-can-id", hex(BUTTON),
               "--episodes", "1", "--shape", "square", "--operator", "tester", "--notes", "button"])
    presser.join(5)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "arms hand-guided" in out and "start/stop with" in out and "episode_000000: complete" in out
    ep = EpisodeStore(store, mode="r").read("episode_000000")
    a = ep.attrs
    assert a["complete"] and a["status"] == "complete" and a["source"] == "hand-guided"
    assert (a["shape"], a["operator"], a["notes"]) == ("square", "tester", "button")
    assert a["robot_order"] == ["chisel_arm", "gripper_arm"] and a["control_hz"] == 60
    assert ep.streams == STREAMS
    devices = a["recording"]["devices"]

    def delivered(name: str, counter: str) -> float:
        return devices[name]["end"][counter] - devices[name]["start"][counter]

    for arm in ("chisel_arm", "gripper_arm"):
        # FRI only monitored: not one position command left for an arm while it was guided
        assert delivered(arm, "position_commands_sent") == 0
        j = ep[f"joints/{arm}"]
        assert len(j["t"]) >= 10 and np.all(np.diff(j["t"]) > 0)
        assert len(j["t"]) <= delivered(arm, "received") + 1
        # the controller's own samples, each once: its time stamps at least one 5 ms send period apart
        assert np.diff(j["device_t"]).min() > 0.005 - 1e-6
        assert np.ptp(j["q"], axis=0).max() > 1e-3  # the arm was moved by hand
    w = ep["wrench/chisel_ft"]
    # the F/T stream is drained: every sample the sensor delivered during the episode
    assert len(w["t"]) >= 0.95 * delivered("chisel_ft", "received") - 5
    assert len(w["t"]) > 2 * len(ep["control"]["t"])
    for cam in ("global_left", "global_right", "chisel_wrist", "gripper_wrist"):
        c = ep[f"camera/{cam}"]
        assert c["color"].shape[1:] == (48, 64, 3) and 2 <= len(c["t"]) <= delivered(cam, "frames") + 1
    assert len(ep["gripper/gripper"]["t"]) >= 2
    ctrl = ep["control"]
    np.testing.assert_allclose(np.diff(ctrl["t"]), 1 / 60, atol=1e-9)
    np.testing.assert_allclose(ctrl["q"][:-1] + ctrl["action"][:-1] / 60, ctrl["q"][1:], atol=1e-9)
    assert ctrl["wrench"].shape[1] == 6 and ctrl["gripper_cmd"].shape[1] == 1 and set(ctrl["phase"]) == {-1}


def test_keys_start_and_stop_and_a_kill_leaves_a_readable_store(cell, tmp_path):
    store = tmp_path / "store"
    proc = subprocess.Popen([sys.executable, "-m", "dpaftg_ctrl", "record", "--cell", str(cell), "--emulate",
                             "--out", str(store)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()

    def key() -> None:
        proc.stdin.write("\n")
        proc.stdin.flush()

    try:
        _wait(lambda: any(ln.startswith("ready:") for ln in lines) or proc.poll() is not None, what="ready")
        assert proc.poll() is None, lines
        key()
        _wait(lambda: any("episode_000000: recording" in ln for ln in lines), what="recording 0")
        time.sleep(1.0)
        key()
        _wait(lambda: any("episode_000000: complete" in ln for ln in lines), what="complete 0")
        key()
        _wait(lambda: any("episode_000001: recording" in ln for ln in lines), what="recording 1")
        # killed once the second episode's F/T rows reached the disk (flushed every 0.5 s)
        _wait((store / "episode_000001" / "wrench" / "chisel_ft" / "t" / "zarr.json").is_file, what="the flush")
        time.sleep(0.6)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    s = EpisodeStore(store, mode="r")
    assert s.episodes() == ["episode_000000"]
    assert s.episodes(include_incomplete=True) == ["episode_000000", "episode_000001"]
    ep = s.read("episode_000001")
    assert ep.attrs["complete"] is False and ep.attrs["status"] == "recording"
    w = ep["wrench/chisel_ft"]
    assert len(w["t"]) > 0 and np.all(np.isfinite(w["force"]))
    assert "joints/chisel_arm" in ep.streams and "control" not in ep.streams
    assert s.read("episode_000000").attrs["status"] == "complete"


def test_a_commanding_fri_session_is_refused():
    from dpaftg_ctrl.cli.record import _commanding
    from dpaftg_ctrl.devices import DeviceHealth

    class Arm:
        def __init__(self, state: str) -> None:
            self.state = state

        def health(self) -> DeviceHealth:
            return DeviceHealth(True, 0.001, {}, self.state, {"session_state": self.state})

    class Cell:
        def __init__(self, gripper_arm: str) -> None:
            self.robots = {"chisel_arm": Arm("MONITORING_READY"), "gripper_arm": Arm(gripper_arm)}

    why = _commanding(Cell("COMMANDING_ACTIVE"))
    assert why is not None and "gripper_arm in COMMANDING_ACTIVE" in why and "chisel_arm" not in why
    assert _commanding(Cell("MONITORING_READY")) is None


def test_a_simulated_cell_is_refused(capsys):
    assert main(["record", "--cell", "configs/cells/sim_pair.yaml", "--out", "/nonexistent/x"]) == 2
    assert "simulated cell" in capsys.readouterr().err
