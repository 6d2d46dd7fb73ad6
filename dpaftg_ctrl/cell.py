"""Cell assembly: the devices of one cell config, built through the registry and opened together.

A :class:`Cell` owns the cell's clock, its :class:`~dpaftg_ctrl.registry.DeviceContext` (shared resources such
as the simulated world, which registers its ``stepper`` and ``task_context`` there) and one device per config
entry. It never imports a concrete driver: every device comes from ``Registry.create``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from dpaftg_ctrl.clock import Clock, SimClock, WallClock
from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.config.devices import DEVICE_SECTIONS, KINDS
from dpaftg_ctrl.devices import Camera, Device, DeviceContext, ForceSensor, Gripper, Robot
from dpaftg_ctrl.registry import Registry, default_registry

__all__ = ["Cell", "CellError"]

log = logging.getLogger(__name__)

_BASES: dict[str, type[Device]] = {"robot": Robot, "force_sensor": ForceSensor, "camera": Camera, "gripper": Gripper}


class CellError(RuntimeError):
    """The cell could not be assembled, opened or closed; the message names the device."""


class Cell:
    """The devices of a cell, by kind and name, in config order.

    ``kinds`` limits which device kinds are built (the planner node opens only the cameras).
    """

    def __init__(self, config: CellConfig, devices: Mapping[str, Mapping[str, Device]], context: DeviceContext):
        self.config = config
        self.context = context
        self.robots: dict[str, Robot] = dict(devices.get("robot", {}))  # type: ignore[arg-type]
        self.force_sensors: dict[str, ForceSensor] = dict(devices.get("force_sensor", {}))  # type: ignore[arg-type]
        self.cameras: dict[str, Camera] = dict(devices.get("camera", {}))  # type: ignore[arg-type]
        self.grippers: dict[str, Gripper] = dict(devices.get("gripper", {}))  # type: ignore[arg-type]
        self._connected = False

    # -- assembly ---------------------------------------------------------------------------------
    @classmethod
    def from_config(cls, cfg: CellConfig, registry: Registry | None = None, clock: Clock | None = None,
                    kinds: Iterable[str] = KINDS) -> Cell:
        """Build every device of ``cfg`` (nothing is opened yet). The clock is simulated for a sim cell."""
        registry = registry or default_registry()
        if clock is None:
            clock = SimClock() if cfg.is_simulated else WallClock()
        context = DeviceContext(clock=clock, cfg=cfg)
        wanted = set(kinds)
        unknown = wanted - set(KINDS)
        if unknown:
            raise ValueError(f"unknown device kinds {sorted(unknown)} (known: {KINDS})")
        devices: dict[str, dict[str, Device]] = {}
        built: list[Device] = []
        try:
            for section, kind in DEVICE_SECTIONS.items():
                if kind not in wanted:
                    continue
                devices[kind] = {}
                for dev_cfg in getattr(cfg, section):
                    try:
                        dev = registry.create(dev_cfg, context)
                    except Exception as exc:
                        raise CellError(f"cell '{cfg.name}': cannot build {kind} '{dev_cfg.name}' "
                                        f"(type {dev_cfg.type}): {exc}") from exc
                    if not isinstance(dev, _BASES[kind]):
                        raise CellError(f"cell '{cfg.name}': driver '{dev_cfg.type}' built a "
                                        f"{type(dev).__name__} for {kind} '{dev_cfg.name}', not a "
                                        f"{_BASES[kind].__name__}")
                    devices[kind][dev_cfg.name] = dev
                    built.append(dev)
        except BaseException:
            for dev in reversed(built):
                _quiet_close(dev)
            _close_resources(context)
            raise
        return cls(cfg, devices, context)

    # -- views ------------------------------------------------------------------------------------
    @property
    def clock(self) -> Clock:
        return self.context.clock

    @property
    def name(self) -> str:
        return self.config.name

    def devices(self) -> list[Device]:
        return [*self.robots.values(), *self.force_sensors.values(), *self.cameras.values(),
                *self.grippers.values()]

    @property
    def robot_order(self) -> list[str]:
        return list(self.robots)

    @property
    def dofs(self) -> list[int]:
        return [r.dof for r in self.robots.values()]

    @property
    def force_sensor_order(self) -> list[str]:
        return list(self.force_sensors)

    @property
    def camera_order(self) -> list[str]:
        return list(self.cameras)

    @property
    def gripper_order(self) -> list[str]:
        return list(self.grippers)

    @property
    def stepper(self) -> Any | None:
        """The simulated world's stepper (``advance(dt)``), None on hardware."""
        return self.context.resources.get("stepper")

    def task_context(self) -> dict[str, Any]:
        """What a human demonstrator knows of the task (from the sim world), ``{}`` when nothing offers it."""
        provider: Callable[[], Mapping[str, Any]] | None = self.context.resources.get("task_context")
        return dict(provider()) if provider is not None else {}

    def hidden_parameters(self) -> dict[str, Any]:
        """Hidden task parameters for the episode record (``resources['task_hidden']``), never for policies."""
        provider = self.context.resources.get("task_hidden")
        if provider is None:
            return {}
        return dict(provider() if callable(provider) else provider)

    # -- lifecycle --------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        """Open every device in config order; on a failure close those already open and raise CellError."""
        if self._connected:
            return
        opened: list[Device] = []
        for dev in self.devices():
            try:
                dev.connect()
            except Exception as exc:
                for other in reversed(opened):
                    _quiet_close(other)
                raise CellError(f"cell '{self.name}': cannot connect {dev.kind} '{dev.name}': {exc}") from exc
            opened.append(dev)
        self._connected = True

    def stop(self) -> None:
        """Controlled stop of every robot and gripper; safe to call from any thread, never raises."""
        for dev in (*self.robots.values(), *self.grippers.values()):
            try:
                dev.stop()
            except Exception:  # a stop must reach every device even if one fails
                log.exception("stop of %s '%s' failed", dev.kind, dev.name)

    def close(self) -> None:
        """Stop, then close every device (reverse order) and the shared resources. Idempotent."""
        self.stop()
        for dev in reversed(self.devices()):
            _quiet_close(dev)
        _close_resources(self.context)
        self._connected = False

    def __enter__(self) -> Cell:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _quiet_close(dev: Device) -> None:
    try:
        dev.close()
    except Exception:
        log.exception("close of %s '%s' failed", dev.kind, dev.name)


def _close_resources(context: DeviceContext) -> None:
    """Close each distinct shared resource that has a ``close()`` (the sim world, a shared CAN bus) once."""
    seen: set[int] = set()
    for key, res in list(context.resources.items()):
        close = getattr(res, "close", None)
        if callable(close) and id(res) not in seen:
            seen.add(id(res))
            try:
                close()
            except Exception:
                log.exception("closing shared resource '%s' failed", key)
    context.resources.clear()
