"""The safety envelope's cross-checks: relations between the safety settings, the rates, the robots' data
sheets and models, the sensors and the devices' addresses, checked with the whole cell at load (and so by
``dpaftg check-config``) before anything moves. Each fault names the file, line and key path that must change.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from dpaftg_ctrl.config.datasheet import DATASHEETS
from dpaftg_ctrl.config.errors import ConfigFault
from dpaftg_ctrl.config.yaml_source import YamlSource

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig
    from dpaftg_ctrl.robot_model import RobotModel

__all__ = ["address_faults", "safety_faults"]

LIMIT_SLACK = 1e-6  # rad, rad/s: rounding of a URDF's limits against the data sheet's degrees


def _hardware(cfg: CellConfig) -> bool:
    return any(r.type != "pybullet" for r in cfg.robots)


def safety_faults(cfg: CellConfig, src: YamlSource, models: dict[int, RobotModel]) -> list[ConfigFault]:
    """``models``: robot index -> its model, for the robots whose model loaded."""
    faults: list[ConfigFault] = []
    s = cfg.safety
    dt = 1.0 / cfg.rates.control_hz
    if _hardware(cfg) and not src.has(("safety",)):
        faults.append(src.fault(("safety",), "a cell with hardware robots needs an explicit 'safety' section "
                                             "(no silent defaults on real arms)"))
    for i, robot in enumerate(cfg.robots):
        model = models.get(i)
        if model is None:
            continue
        sheet = DATASHEETS.get(robot.model)
        if sheet is None:
            faults.append(src.fault(("robots", i, "model"), f"no data sheet for robot model '{robot.model}' "
                                                            f"(known: {sorted(DATASHEETS)})"))
            continue
        lim = model.limits
        if model.dof != len(sheet.q_max):
            faults.append(src.fault(("robots", i, "model"), f"model has {model.dof} joints, the {sheet.kind} "
                                                            f"{len(sheet.q_max)}"))
            continue
        q_sheet, qd_sheet = np.array(sheet.q_max), np.array(sheet.qd_max)
        for j in range(model.dof):
            if lim.q_min[j] < -q_sheet[j] - LIMIT_SLACK or lim.q_max[j] > q_sheet[j] + LIMIT_SLACK:
                faults.append(src.fault(("robots", i, "model"),
                                        f"joint {j + 1} range [{lim.q_min[j]:.4f}, {lim.q_max[j]:.4f}] rad exceeds "
                                        f"the {sheet.kind} data sheet (+-{q_sheet[j]:.4f})"))
            if not 0 < lim.qd_max[j] <= qd_sheet[j] + LIMIT_SLACK:
                faults.append(src.fault(("robots", i, "model"),
                                        f"joint {j + 1} velocity limit {lim.qd_max[j]:.4f} rad/s exceeds the "
                                        f"{sheet.kind} data sheet ({qd_sheet[j]:.4f})"))
        if cfg.rates.control_hz > sheet.link_hz:
            faults.append(src.fault(("rates", "control_hz"), f"{cfg.rates.control_hz:g} Hz is faster than the "
                                                             f"{sheet.kind}'s command link ({sheet.link_hz:g} Hz)"))
        period = getattr(robot, "send_period_ms", None)
        if isinstance(period, float) and cfg.rates.control_hz > 1000.0 / period:
            faults.append(src.fault(("rates", "control_hz"),
                                    f"{cfg.rates.control_hz:g} Hz is faster than robot '{robot.name}' sends its "
                                    f"state ({1000.0 / period:g} Hz at send_period_ms {period:g})"))
        acc = s.accelerations
        if len(acc) not in (1, model.dof):
            continue  # reported by the caller
        accel = np.broadcast_to(np.array(acc), (model.dof,))
        key = ("safety", "acceleration_limit")
        for j in range(model.dof):
            at = (*key, j) if len(acc) > 1 else key
            if accel[j] > sheet.max_acceleration:
                faults.append(src.fault(at, f"{accel[j]:g} rad/s^2 exceeds the {sheet.kind}'s bound "
                                            f"({sheet.max_acceleration:g} rad/s^2, docs/safety.md)"))
            elif accel[j] * dt > s.velocity_fraction * lim.qd_max[j]:
                faults.append(src.fault(at, f"{accel[j]:g} rad/s^2 changes joint {j + 1}'s command by more than its "
                                            f"velocity limit in one {dt * 1e3:.4g} ms tick"))
            if len(acc) == 1 and any(f.path == key for f in faults):
                break
        span = float(np.min(lim.q_max - lim.q_min))
        if not 2 * s.position_margin + 2 * s.limit_tolerance < span:
            faults.append(src.fault(("safety", "position_margin"),
                                    f"{s.position_margin} rad from both limits (plus limit_tolerance) leaves no "
                                    f"range of the smallest joint ({span:.4f} rad)"))
        box = s.workspace.get(robot.name)
        if box is not None:
            faults += _box_faults(src, robot.name, box, base=robot.base_pose.matrix(), reach=sheet.reach,
                                  model=model, tool_frame=robot.tool_frame)
    if len(cfg.robots) >= 2 and not s.min_arm_distance > 0:
        faults.append(src.fault(("safety", "min_arm_distance"), "must be > 0 in a cell with two arms"))
    for k, sensor in enumerate(cfg.force_sensors):
        nyquist = sensor.rate_hz / 2
        if s.force_filter_hz > nyquist:
            faults.append(src.fault(("safety", "force_filter_hz"),
                                    f"{s.force_filter_hz:g} Hz is above half the sample rate of "
                                    f"'{sensor.name}' ({nyquist:g} Hz)"))
        if sensor.rate_hz < cfg.rates.control_hz:
            faults.append(src.fault(("force_sensors", k, "rate_hz"),
                                    f"{sensor.rate_hz:g} Hz is slower than the control loop "
                                    f"({cfg.rates.control_hz:g} Hz)"))
    if s.solver_time_limit_s > dt:
        faults.append(src.fault(("safety", "solver_time_limit_s"),
                                f"{s.solver_time_limit_s:g} s is longer than one control period ({dt:.4g} s)"))
    if s.stale_joint_s < dt:
        faults.append(src.fault(("safety", "stale_joint_s"),
                                f"{s.stale_joint_s:g} s is shorter than one control period ({dt:.4g} s)"))
    return faults


def _box_faults(src: YamlSource, robot: str, box: Any, *, base: np.ndarray, reach: float, model: RobotModel,
                tool_frame: str) -> list[ConfigFault]:
    """The tool point must be able to be in the box: its nearest point within reach of the shoulder."""
    path = ("safety", "workspace", robot)
    try:
        model.update(np.zeros(model.dof))
        shoulder_local = model.data.oMi[2].translation.copy()  # axis 2 at the stretched pose
        tool_local = np.linalg.inv(base) @ np.append(model.frame_position(tool_frame), 1.0)
    except Exception:
        return []
    tool_reach = max(reach, float(np.linalg.norm(tool_local[:3] - shoulder_local)))
    shoulder = base[:3, :3] @ shoulder_local + base[:3, 3]
    lo, hi = np.array(box.min), np.array(box.max)
    nearest = np.clip(shoulder, lo, hi)
    gap = float(np.linalg.norm(nearest - shoulder))
    out = []
    if gap > tool_reach:
        out.append(src.fault(path, f"the box is {gap:.3f} m from the shoulder of '{robot}', beyond its reach "
                                   f"({tool_reach:.3f} m with the tool)"))
    if np.any(hi - lo > 2 * tool_reach):
        out.append(src.fault(path, f"the box is larger than the reach of '{robot}' (2 x {tool_reach:.3f} m): it "
                                   "bounds nothing"))
    return out


def _same(values: list[tuple[Any, tuple[str | int, ...]]], what: str, src: YamlSource) -> list[ConfigFault]:
    faults, seen = [], {}
    for key, path in values:
        if key in seen:
            faults.append(src.fault(path, f"{what} already used by {format_first(src, seen[key])}"))
        else:
            seen[key] = path
    return faults


def format_first(src: YamlSource, path: tuple[str | int, ...]) -> str:
    from dpaftg_ctrl.config.errors import format_path

    return f"{format_path(path[:2])} (line {src.line_of(path)})"


def address_faults(cfg: CellConfig) -> list[tuple[str, list[tuple[Any, tuple[str | int, ...]]]]]:
    """Groups of (address, path) that must be unique, with what they are."""
    groups: dict[str, list[tuple[Any, tuple[str | int, ...]]]] = {}
    from dpaftg_ctrl.config.devices import DEVICE_SECTIONS

    for section in DEVICE_SECTIONS:
        for i, dev in enumerate(getattr(cfg, section)):
            port = getattr(dev, "port", None)
            if dev.type == "kuka_fri":
                groups.setdefault("FRI port", []).append((port, (section, i, "port")))
                host = getattr(dev, "controller_host", None)
                if host is not None:
                    groups.setdefault("FRI controller_host", []).append((host, (section, i, "controller_host")))
            elif dev.type == "ati_netft":
                groups.setdefault("sensor host", []).append((getattr(dev, "host", None), (section, i, "host")))
            elif dev.type == "realsense" and getattr(dev, "playback_file", None) is None:
                groups.setdefault("camera serial", []).append((getattr(dev, "serial", None),
                                                               (section, i, "serial")))
            elif dev.type == "can_gripper":
                key = (getattr(dev, "interface", None), getattr(dev, "channel", None), getattr(dev, "node_id", None))
                groups.setdefault("CAN node id on this bus", []).append((key, (section, i, "node_id")))
    return list(groups.items())


def unique_address_faults(cfg: CellConfig, src: YamlSource) -> list[ConfigFault]:
    faults: list[ConfigFault] = []
    for what, values in address_faults(cfg):
        faults += _same(values, what, src)
    for i, robot in enumerate(cfg.robots):
        if robot.type == "kuka_fri" and getattr(robot, "controller_host", None) is None:
            faults.append(src.fault(("robots", i, "controller_host"),
                                    "a hardware FRI robot needs its controller_host (datagrams from any other "
                                    "sender are dropped)"))
    return faults

