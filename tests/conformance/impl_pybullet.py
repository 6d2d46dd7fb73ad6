"""The PyBullet devices in the conformance suite, each in a light world of its own (one arm, small images)."""

from __future__ import annotations

from contextlib import contextmanager

from harness import Harness, HarnessFactory

from dpaftg_ctrl.cell import build_device
from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.config import parse_cell_config
from dpaftg_ctrl.devices import DeviceContext

_BASE = """
name: conformance_sim
rates: {control_hz: 60, planner_hz: 5}
simulation: {physics_hz: 1200, workpiece: square, bonds: {count: 8}}
robots:
  - {name: arm, type: pybullet, tool_frame: %(tool)s, base_pose: {xyz: [0.0, -0.45, 0.0]},
     initial_q: [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]}
"""
_EXTRA = {
    "robot": ("chisel_tip", ""),
    "force_sensor": ("chisel_tip", "force_sensors:\n  - {name: ft, type: pybullet, robot: arm, rate_hz: 1200}\n"),
    "camera": ("chisel_tip", "cameras:\n  - {name: cam, type: pybullet, width: 32, height: 24, mount: world,"
                             " pose: {xyz: [0.6, -0.9, 0.7], rpy: [-2.2, 0.0, 0.0]}}\n"),
    "gripper": ("gripper_tcp", "grippers:\n  - {name: grip, type: pybullet, robot: arm}\n"),
}


def _factory(kind: str):
    @contextmanager
    def make():
        tool, extra = _EXTRA[kind]
        cfg = parse_cell_config(_BASE % {"tool": tool} + extra, f"<conformance {kind}>")
        clock = SimClock()
        context = DeviceContext(clock=clock, cfg=cfg)
        dev_cfg = {"robot": cfg.robots, "force_sensor": cfg.force_sensors, "camera": cfg.cameras,
                   "gripper": cfg.grippers}[kind][0]
        device = build_device(dev_cfg, context)
        stepper = context.world.stepper
        try:
            yield Harness(device, stepper.advance)
        finally:
            device.close()
            stepper.close()

    return make


HARNESSES = {kind: [HarnessFactory("pybullet", _factory(kind))] for kind in _EXTRA}
