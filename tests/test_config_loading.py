"""Cell configs: the shipped ones validate; each broken one is refused with its line and key path."""

from __future__ import annotations

import json
import re
import tracemalloc
from pathlib import Path

import pytest

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.config import ConfigError, cell_schema, load_cell_config, parse_cell_config
from dpaftg_ctrl.config.errors import format_path

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "configs" / "cells").glob("*.yaml"))
BROKEN = sorted((ROOT / "tests" / "data" / "bad_configs").glob("*.yaml"))
EXPECT = re.compile(r"^# expect: (\d+) (\S+) (.+)$")


def test_there_are_enough_broken_configs():
    assert len(BROKEN) >= 64  # 24 of the loader and schema, 40+ of the safety envelope (issue 12)


@pytest.mark.parametrize("path", BROKEN, ids=lambda p: p.name)
def test_broken_config_is_refused_within_100_mb(path):
    """Refused before anything is built or expanded (memory, not wall time: tests assert no timings)."""
    tracemalloc.start()
    with pytest.raises(ConfigError):
        load_cell_config(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 100e6, peak


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_cell_configs_validate(path):
    cfg = load_cell_config(path)
    assert cfg.robots and cfg.rates.ticks_per_plan == 12


def test_lab_cell_has_the_papers_devices():
    cfg = load_cell_config(ROOT / "configs/cells/lab_iiwa_pair.yaml")
    assert [r.type for r in cfg.robots] == ["kuka_fri", "kuka_fri"]
    assert sorted(r.port for r in cfg.robots) == [30200, 30201]
    assert cfg.force_sensors[0].type == "ati_netft" and cfg.force_sensors[0].robot == "chisel_arm"
    products = sorted(c.product for c in cfg.cameras)
    assert products == ["D405", "D415", "D415", "D415"]
    assert cfg.grippers[0].type == "can_gripper"


@pytest.mark.parametrize("path", BROKEN, ids=lambda p: p.name)
def test_broken_config_is_refused_with_line_and_key_path(path):
    match = EXPECT.match(path.read_text().splitlines()[0])
    assert match, f"{path.name}: first line must be '# expect: LINE KEY.PATH reason words'"
    line, key_path, words = int(match.group(1)), match.group(2), match.group(3)
    with pytest.raises(ConfigError) as info:
        load_cell_config(path)
    faults = info.value.faults
    hits = [f for f in faults if f.line == line and format_path(f.path) == key_path and words in f.reason]
    assert hits, f"expected a fault at line {line}, key {key_path}, with '{words}'; got:\n{info.value}"
    for fault in faults:
        assert str(fault).startswith(f"{path}:{fault.line}: ")


def test_check_config_cli_exit_codes(capsys):
    assert main(["check-config", *map(str, SHIPPED)]) == 0
    assert "ok" in capsys.readouterr().out
    bad = BROKEN[3]
    assert main(["check-config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and all(re.match(rf"^{re.escape(str(bad))}:\d+: \S+: .+", line) for line in err)


def test_config_schema_cli_prints_a_json_schema(capsys):
    assert main(["config-schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["type"] == "object" and "robots" in schema["properties"]
    assert schema == json.loads(json.dumps(cell_schema()))


def test_loading_never_executes_code(tmp_path):
    marker = tmp_path / "pwned"
    text = f"name: x\nrobots: !!python/object/apply:os.system ['touch {marker}']\n"
    with pytest.raises(ConfigError):
        parse_cell_config(text)
    assert not marker.exists()


def test_every_fault_is_reported_not_just_the_first():
    text = "name: x\nbogus: 1\nrates: {control_hz: -1}\nrobots:\n  - {name: a, type: kuka_fri, port: 0}\n"
    with pytest.raises(ConfigError) as info:
        parse_cell_config(text, "cell.yaml")
    paths = {format_path(f.path) for f in info.value.faults}
    assert {"bogus", "rates.control_hz", "robots[0].port"} <= paths
