"""Driver registry: built-ins resolve lazily; third-party drivers arrive through entry points."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.config import ConfigError, parse_cell_config
from dpaftg_ctrl.devices import DeviceContext
from dpaftg_ctrl.registry import BUILTIN_DRIVERS, DriverSpec, Registry

PLUGIN = textwrap.dedent('''
    from typing import Literal
    from dpaftg_ctrl.config.devices import RobotConfig
    from dpaftg_ctrl.registry import DriverSpec

    class DemoRobotConfig(RobotConfig):
        type: Literal["demo_robot"] = "demo_robot"
        speed: float = 1.0

    def make(config, context):
        return ("demo-robot", config.name, context.clock)

    SPECS = [DriverSpec("robot", "demo_robot", DemoRobotConfig, make)]
''')


def test_builtin_config_classes_resolve():
    reg = Registry(load_entry_points=False)
    for spec in BUILTIN_DRIVERS:
        cls = reg.config_class(spec.kind, spec.type)
        assert cls.kind == spec.kind
        assert cls.model_fields["type"].default == spec.type


def test_validating_a_cell_imports_no_device_library():
    """Checking a config must not import pybullet, pyrealsense2, python-can or torch (fresh interpreter)."""
    probe = ("import sys; from dpaftg_ctrl.config import load_cell_config\n"
             "for f in sys.argv[1:]: load_cell_config(f)\n"
             "print(sorted(m for m in ('pybullet', 'pyrealsense2', 'can', 'torch', 'zenoh') if m in sys.modules))")
    cells = sorted(str(p) for p in (Path(__file__).parents[1] / "configs" / "cells").glob("*.yaml"))
    out = subprocess.run([sys.executable, "-c", probe, *cells], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_unknown_type_lists_the_known_ones():
    with pytest.raises(KeyError, match=r"registered: \[.kuka_fri., .pybullet.\]"):
        Registry(load_entry_points=False).spec("robot", "ur5e")


def test_entry_point_driver_is_registered_and_validates(tmp_path, monkeypatch):
    (tmp_path / "demo_plugin.py").write_text(PLUGIN)
    dist = tmp_path / "demo_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: demo-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[dpaftg.drivers]\ndemo = demo_plugin:SPECS\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = Registry()
    assert "demo_robot" in reg.types("robot")
    cfg = parse_cell_config("name: c\nrobots:\n  - {name: arm, type: demo_robot, speed: 2.0}\nsafety: {}\n",
                            registry=reg)  # a hardware robot: its safety section must be there
    assert cfg.robots[0].speed == 2.0
    clock = SimClock()
    assert reg.factory("robot", "demo_robot")(cfg.robots[0], DeviceContext(clock, cfg)) == ("demo-robot", "arm", clock)
    with pytest.raises(ConfigError, match=r"robots\[0\]\.speed"):
        parse_cell_config("name: c\nrobots:\n  - {name: arm, type: demo_robot, speed: fast}\n", registry=reg)


def test_broken_entry_point_does_not_break_the_builtins(tmp_path, monkeypatch):
    dist = tmp_path / "broken_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[dpaftg.drivers]\nbroken = no_such_module:SPECS\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = Registry()
    assert reg.entry_point_errors and "no_such_module" in reg.entry_point_errors[0]
    assert "kuka_fri" in reg.types("robot")


def test_conflicting_registration_is_refused():
    reg = Registry(load_entry_points=False)
    with pytest.raises(ValueError, match="already registered"):
        reg.register(DriverSpec("robot", "kuka_fri", "x:Y", "x:Z"))
    with pytest.raises(ValueError, match="unknown kind"):
        reg.register(DriverSpec("arm", "x", "x:Y", "x:Z"))  # type: ignore[arg-type]


def test_shared_resources_are_built_once():
    ctx = DeviceContext(SimClock())
    calls = []
    a = ctx.shared("world", lambda: calls.append(1) or object())
    b = ctx.shared("world", lambda: calls.append(1) or object())
    assert a is b and len(calls) == 1


def test_load_policy_refuses_what_is_not_a_policy(tmp_path):
    from dpaftg_ctrl.policy_registry import load_policy

    with pytest.raises(ValueError, match=r"no config\.json"):
        load_policy(tmp_path, None)
    (tmp_path / "config.json").write_text('{"format_version": 1}')
    with pytest.raises(ValueError, match="names no policy"):
        load_policy(tmp_path, None)
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="unreadable"):
        load_policy(tmp_path, None)
    with pytest.raises(ValueError, match="neither a checkpoint directory nor unknown policy 'nope'"):
        load_policy("nope", None)


def test_references_resolve_to_what_they_name_and_refuse_what_is_not_one():
    from dpaftg_ctrl.refs import resolve

    assert resolve("dpaftg_ctrl.registry:Registry.types") is Registry.types
    assert resolve(Registry) is Registry  # a table row may hold the object itself
    with pytest.raises(ValueError, match="not a reference"):
        resolve("dpaftg_ctrl.registry.Registry")
    with pytest.raises(ModuleNotFoundError):
        resolve("dpaftg_ctrl.no_such_module:x")
    with pytest.raises(AttributeError):
        resolve("dpaftg_ctrl.registry:NoSuchName")


def test_a_checkpoint_naming_an_unknown_policy_is_refused_with_the_names_known(tmp_path):
    from dpaftg_ctrl.policy_registry import load_policy

    (tmp_path / "config.json").write_text('{"policy": "no_such_family"}')
    with pytest.raises(ValueError, match=r"unknown policy 'no_such_family'; known: \[.*'dpaftg'"):
        load_policy(tmp_path, None)


def test_every_list_of_policy_names_comes_from_the_policy_table():
    """Adding a row to the table is what adds a policy to train, reproduce and bench (docs/adding-a-policy.md)."""
    import argparse

    from dpaftg_ctrl.bench import baselines as bench_baselines
    from dpaftg_ctrl.cli import train
    from dpaftg_ctrl.evaluation import reproduce
    from dpaftg_ctrl.policy_registry import BUILTIN_POLICIES, policy_names, policy_spec
    from dpaftg_ctrl.refs import resolve

    rows = {s.name: s for s in BUILTIN_POLICIES}
    assert len(rows) == len(BUILTIN_POLICIES)  # one row per name
    baselines = tuple(n for n, s in rows.items() if s.family == "baseline")
    assert baselines == policy_names("baseline") == reproduce.BASELINES == ("dp", "dp_force", "rdp", "bc")
    assert {reproduce.ENTRY_RUNS[rows[n].label] for n in baselines} == set(baselines)
    sub = argparse.ArgumentParser().add_subparsers()
    bench_baselines.register(sub)
    assert sub.choices["baselines"]._option_string_actions["--policy"].choices == baselines
    for name, spec in rows.items():  # every reference of the table names something that exists
        assert callable(resolve(spec.loader)), name
        if spec.trainer is not None:
            assert callable(resolve(spec.trainer)), name
            assert train.trainer_of(name) == spec.trainer
    assert train.trainer_of("not a policy") == policy_spec("dpaftg").trainer  # its trainer reports the fault


def test_every_builtin_driver_with_an_emulator_names_one_that_exists():
    from dpaftg_ctrl.refs import resolve

    reg = Registry(load_entry_points=False)
    have = {spec.type: spec.emulator for spec in BUILTIN_DRIVERS if spec.emulator is not None}
    assert set(have) == {"kuka_fri", "ati_netft", "realsense", "can_gripper"}  # pybullet is its own emulator
    for spec in BUILTIN_DRIVERS:
        assert reg.emulator(spec.kind, spec.type) == spec.emulator
        if spec.emulator is not None:
            assert callable(resolve(spec.emulator)), spec.type
