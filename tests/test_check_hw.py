"""``dpaftg check-hw``: every device of the lab cell against its emulator; faults give a non-zero exit."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from dpaftg_ctrl.cli import main

LAB = Path(__file__).resolve().parents[1] / "configs" / "cells" / "lab_iiwa_pair.yaml"


def test_emulated_lab_cell_passes_and_reports_every_device(tmp_path, capsys):
    out = tmp_path / "report.json"
    names = ["chisel_arm", "gripper_arm", "chisel_ft", "gripper"]
    if _realsense_usable():
        names += ["global_left", "global_right", "chisel_wrist", "gripper_wrist"]
    only = [] if len(names) == 8 else ["--only", *names]  # without pyrealsense2 the cameras cannot be emulated
    rc = main(["check-hw", "--cell", str(LAB), "--emulate", "--duration", "0.6", "--json", str(out), *only])
    text = capsys.readouterr().out
    reports = {r["name"]: r for r in json.loads(out.read_text())}
    assert rc == 0, text
    assert set(reports) == set(names)
    for r in reports.values():
        assert r["ok"] and r["rate_hz"] > 0 and r["latency_p99_s"] is not None and r["sample"], r
        assert f"OK    {r['kind']:<12} {r['name']}" in text
    assert reports["chisel_ft"]["rate_hz"] > 500
    assert f"{len(names)}/{len(names)} devices OK" in text


def _realsense_usable() -> bool:
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        return False
    return True


def test_a_silent_sensor_is_a_fault_with_the_reason(tmp_path, capsys):
    cell = yaml.safe_load(LAB.read_text())
    ft = cell["force_sensors"][0]
    ft.update(host="127.0.0.1", port=9, counts_per_force=1e6, counts_per_torque=1e6, connect_timeout=0.2)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(cell))
    rc = main(["check-hw", "--cell", str(path), "--only", "chisel_ft", "--duration", "0.2"])
    text = capsys.readouterr().out
    assert rc == 1
    assert "FAULT force_sensor chisel_ft" in text and "no RDT record" in text and "0/1 devices OK" in text


def test_a_bad_config_exits_2(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\nrobots: []\nforce_sensors: [{name: f, type: ati_netft, robot: r}]\n")
    assert main(["check-hw", "--cell", str(path)]) == 2
    assert "host" in capsys.readouterr().err


def test_unknown_device_name_exits_2(capsys):
    assert main(["check-hw", "--cell", str(LAB), "--only", "nope"]) == 2


class _Flaky:
    """A device whose health reads ``states`` in turn, then the last one for good."""

    def __init__(self, *states: str) -> None:
        self.states = list(states)

    def health(self):
        from dpaftg_ctrl.devices import DeviceHealth

        state = self.states.pop(0) if len(self.states) > 1 else self.states[0]
        return DeviceHealth(True, 0.001, {}, state)


def test_a_stream_stale_for_an_instant_is_noted_not_failed():
    from dpaftg_ctrl.cli.hw import DeviceReport, _settled_health

    rep = DeviceReport("ft", "force_sensor", "ati_netft")
    assert _settled_health(_Flaky("stale", "stale", "streaming"), rep).state == "streaming"
    assert rep.notes and "'stale'" in rep.notes[0] and not rep.faults
    dead = DeviceReport("ft", "force_sensor", "ati_netft")
    assert _settled_health(_Flaky("stale"), dead).state == "stale" and not dead.notes
