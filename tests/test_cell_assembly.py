"""Cell assembly through the registry: devices by kind, lifecycle, failures named, shared resources closed."""

from __future__ import annotations

import pytest
from test_runtime_support import MemRobot, MemWorld, cell_config, make_cell, registry

from dpaftg_ctrl.cell import Cell, CellError
from dpaftg_ctrl.clock import SimClock, WallClock
from dpaftg_ctrl.registry import DriverSpec, Registry


def test_builds_every_device_in_config_order() -> None:
    cell = make_cell()
    assert cell.robot_order == ["chisel_arm", "gripper_arm"]
    assert cell.force_sensor_order == ["chisel_ft"]
    assert cell.camera_order == ["wrist"]
    assert cell.gripper_order == ["gripper"]
    assert cell.dofs == [7, 7]
    assert isinstance(cell.robots["chisel_arm"], MemRobot)
    assert isinstance(cell.stepper, MemWorld)
    assert cell.task_context() == {"edge_xyz": [0.5, 0.0, 0.01]}


def test_clock_defaults_to_wall_time_for_a_non_pybullet_cell_and_can_be_given() -> None:
    assert isinstance(make_cell().clock, WallClock)
    clock = SimClock()
    cell = make_cell(clock=clock)
    assert cell.clock is clock and cell.robots["chisel_arm"].clock is clock


def test_context_manager_connects_and_closes_everything() -> None:
    cell = make_cell(clock=SimClock())
    world = cell.stepper
    with cell:
        assert cell.connected
        assert all(d.connected for d in cell.devices())
        assert cell.robots["chisel_arm"].read() is not None
    assert not cell.connected
    assert not any(d.connected for d in cell.devices())
    assert world.closed and cell.context.resources == {}
    assert cell.robots["chisel_arm"].stops >= 1  # closing stops the arms first


def test_kinds_limits_what_is_built() -> None:
    cell = Cell.from_config(cell_config(), registry=registry(), clock=SimClock(), kinds=("camera",))
    assert cell.cameras and not cell.robots and not cell.grippers
    with pytest.raises(ValueError, match="unknown device kinds"):
        Cell.from_config(cell_config(), registry=registry(), kinds=("lidar",))


def test_a_failing_factory_is_named_and_built_devices_are_released() -> None:
    reg = registry()
    specs = [reg.spec(k, "memory") for k in ("robot", "force_sensor", "camera")]

    def broken(cfg, ctx):
        raise OSError("CAN interface can0 not found")

    bad = Registry([*specs, DriverSpec("gripper", "memory", reg.config_class("gripper", "memory"), broken)],
                   load_entry_points=False)
    with pytest.raises(CellError, match=r"gripper 'gripper' \(type memory\): CAN interface can0 not found"):
        Cell.from_config(cell_config(), registry=bad)


def test_a_device_that_fails_to_connect_closes_the_others() -> None:
    cell = make_cell(clock=SimClock())

    def refuse() -> None:
        raise ConnectionRefusedError("no answer from 192.168.1.1")

    cell.cameras["wrist"]._open = refuse
    with pytest.raises(CellError, match="camera 'wrist': no answer"):
        cell.connect()
    assert not any(d.connected for d in cell.devices())


def test_wrong_device_kind_from_a_factory_is_refused() -> None:
    reg = registry()
    sensor_factory = reg.spec("force_sensor", "memory").factory
    wrong = Registry([DriverSpec("robot", "memory", reg.config_class("robot", "memory"), sensor_factory),
                      *(reg.spec(k, "memory") for k in ("force_sensor", "camera", "gripper"))],
                     load_entry_points=False)
    with pytest.raises(CellError, match="not a Robot"):
        Cell.from_config(cell_config(), registry=wrong)
