"""Loading the cell config (:class:`~dpaftg_ctrl.config.cell_config.CellConfig`, re-exported here).

``load_cell_config(path)`` reads a YAML file with the safe loader, validates it into typed models and refuses
it with every fault's file, line and key path (:class:`ConfigError`) before anything moves.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Union

from pydantic import Field, create_model

from dpaftg_ctrl.config.base import validate_source
from dpaftg_ctrl.config.cell_config import CellConfig
from dpaftg_ctrl.config.devices import (
    DEVICE_SECTIONS,
    CameraConfig,
    ForceSensorConfig,
    GripperConfig,
    RobotConfig,
)
from dpaftg_ctrl.config.envelope import safety_faults, unique_address_faults
from dpaftg_ctrl.config.errors import ConfigError, ConfigFault
from dpaftg_ctrl.config.overrides import apply_overrides
from dpaftg_ctrl.config.rates import integer_ratio
from dpaftg_ctrl.config.user_limits import user_limit_faults
from dpaftg_ctrl.config.yaml_source import YamlSource, load_yaml, parse_yaml
from dpaftg_ctrl.registry import Registry, default_registry

__all__ = ["CellConfig", "cell_model", "cell_schema", "load_cell_config", "parse_cell_config"]


def _device_field(registry: Registry, kind: str, base: type) -> Any:
    classes = registry.config_classes(kind)
    if not classes:
        return base
    if len(classes) == 1:
        return classes[0]
    return Annotated[Union[tuple(classes)], Field(discriminator="type")]  # noqa: UP007


@lru_cache(maxsize=8)
def _cell_model_for(registry: Registry) -> type[CellConfig]:
    fields: dict[str, Any] = {}
    bases = {"robot": RobotConfig, "force_sensor": ForceSensorConfig, "camera": CameraConfig,
             "gripper": GripperConfig}
    for section, kind in DEVICE_SECTIONS.items():
        item = _device_field(registry, kind, bases[kind])
        fields[section] = (tuple[item, ...], ... if section == "robots" else ())
    return create_model("CellConfigModel", __base__=CellConfig, **fields)


def cell_model(registry: Registry | None = None) -> type[CellConfig]:
    """The CellConfig model with the device unions of ``registry`` (default: built-ins + entry points)."""
    return _cell_model_for(registry or default_registry())


def cell_schema(registry: Registry | None = None) -> dict[str, Any]:
    schema = cell_model(registry).model_json_schema()
    schema["title"] = "dpaftg cell config"
    return schema


def _semantic_faults(cfg: CellConfig, src: YamlSource, registry: Registry) -> list[ConfigFault]:
    """Cross-field checks: unique names, references between devices, rates, known frames and limits."""
    faults: list[ConfigFault] = []
    if not cfg.robots:
        faults.append(src.fault(("robots",), "a cell needs at least one robot"))
    seen: dict[str, tuple[str | int, ...]] = {}
    for section in DEVICE_SECTIONS:
        for i, dev in enumerate(getattr(cfg, section)):
            path = (section, i, "name")
            if dev.name in seen:
                first = src.line_of(seen[dev.name])
                faults.append(src.fault(path, f"duplicate device name '{dev.name}' (first on line {first})"))
            else:
                seen[dev.name] = path
    robots = set(cfg.robot_names)
    for section, key in (("force_sensors", "robot"), ("grippers", "robot"), ("cameras", "mount")):
        for i, dev in enumerate(getattr(cfg, section)):
            ref = getattr(dev, key)
            if section == "cameras" and ref == "world":
                continue
            if ref not in robots:
                faults.append(src.fault((section, i, key), f"no robot named '{ref}' (robots: {sorted(robots)})"))
    from dpaftg_ctrl.robot_model import RobotModel

    models: dict[int, RobotModel] = {}
    for i, robot in enumerate(cfg.robots):
        try:
            model = robot.robot_model(placed=False)
        except FileNotFoundError as exc:
            faults.append(src.fault(("robots", i, "model"), str(exc)))
            continue
        except Exception as exc:
            faults.append(src.fault(("robots", i, "model"), f"cannot load model '{robot.model}': {exc}"))
            continue
        models[i] = model
        if not model.model.existFrame(robot.tool_frame):
            faults.append(src.fault(("robots", i, "tool_frame"), f"no frame '{robot.tool_frame}' in model "
                                                                 f"'{robot.model}'"))
        if robot.initial_q is not None:
            if len(robot.initial_q) != model.dof:
                faults.append(src.fault(("robots", i, "initial_q"),
                                        f"expected {model.dof} joint values, got {len(robot.initial_q)}"))
            else:
                for j, (v, lo, hi) in enumerate(zip(robot.initial_q, model.limits.q_min, model.limits.q_max,
                                                     strict=True)):
                    if not lo <= v <= hi:
                        faults.append(src.fault(("robots", i, "initial_q", j),
                                                f"{v} rad outside the joint limits [{lo:.4f}, {hi:.4f}]"))
        acc = cfg.safety.acceleration_limit
        if isinstance(acc, tuple) and len(acc) != model.dof:
            faults.append(src.fault(("safety", "acceleration_limit"),
                                    f"expected 1 or {model.dof} values, got {len(acc)}"))
        weights = cfg.safety.command_weights
        if weights is not None and len(weights) != model.dof:
            faults.append(src.fault(("safety", "command_weights"), f"expected {model.dof} values, got "
                                                                   f"{len(weights)}"))
    faults += safety_faults(cfg, src, models)
    faults += unique_address_faults(cfg, src)
    faults += user_limit_faults(cfg.safety.limits, robots, src)
    for name in cfg.safety.workspace:
        if name not in robots:
            faults.append(src.fault(("safety", "workspace", name), f"no robot named '{name}'"))
    if cfg.is_simulated:
        if cfg.simulation is None:
            faults.append(src.fault(("simulation",), "devices of type 'pybullet' need a 'simulation' section"))
        elif integer_ratio(cfg.simulation.physics_hz, cfg.rates.control_hz) is None:
            faults.append(src.fault(("simulation", "physics_hz"),
                                    f"physics_hz ({cfg.simulation.physics_hz}) must be a whole multiple of "
                                    f"control_hz ({cfg.rates.control_hz})"))
    return faults


def _validate(src: YamlSource, registry: Registry | None) -> CellConfig:
    registry = registry or default_registry()
    cfg = validate_source(cell_model(registry), src)
    faults = _semantic_faults(cfg, src, registry)
    if faults:
        raise ConfigError(faults)
    return cfg


def load_cell_config(path: str | Path, registry: Registry | None = None, *,
                     overrides: Sequence[str] = ()) -> CellConfig:
    """Load and validate a cell file with its ``--set`` overrides applied (``config.overrides``); raises
    :class:`ConfigError` listing every fault."""
    return _validate(apply_overrides(load_yaml(path), overrides), registry)


def parse_cell_config(text: str, file: str = "<string>", registry: Registry | None = None) -> CellConfig:
    return _validate(parse_yaml(text, file), registry)
