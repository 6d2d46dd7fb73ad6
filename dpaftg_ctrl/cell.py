"""Cell assembly: the devices of one cell config, built through the registry and opened together.

A :class:`Cell` owns the cell's clock, its :class:`~dpaftg_ctrl.devices.DeviceContext` (shared resources, and
the simulated world's :class:`~dpaftg_ctrl.world.WorldHooks` where there is one) and one device per config
entry. It never imports a concrete driver: every device comes from ``Registry.create``. The runtime reads the
world's hooks only through the cell's accessors below.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.clock import Clock, SimClock, WallClock
from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.config.devices import DEVICE_SECTIONS, KINDS, DeviceConfig
from dpaftg_ctrl.devices import Camera, Device, DeviceContext, ForceSensor, Gripper, Robot
from dpaftg_ctrl.registry import Registry, default_registry

if TYPE_CHECKING:
    from dpaftg_ctrl.world import Stepper, TaskSignalsView, WorldHooks

__all__ = ["Cell", "CellError", "build_device"]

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
                        dev = build_device(dev_cfg, context, registry)
                    except CellError as exc:
                        raise CellError(f"cell '{cfg.name}': {exc}") from exc.__cause__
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
    def world(self) -> WorldHooks | None:
        """The simulated world's hooks, None on hardware."""
        return self.context.world

    @property
    def stepper(self) -> Stepper | None:
        """The simulated world's stepper (``advance(dt)``), None on hardware."""
        world = self.context.world
        return world.stepper if world is not None else None

    def reset_world(self, seed: int) -> None:
        """A new episode of the simulated world for ``seed`` (robots home, a new draw); nothing on hardware."""
        if self.context.world is not None:
            self.context.world.reset(seed)

    def task_context(self) -> dict[str, Any]:
        """What a human demonstrator knows of the task (from the sim world), ``{}`` when nothing offers it."""
        world = self.context.world
        return dict(world.task_context()) if world is not None else {}

    def hidden_parameters(self) -> dict[str, Any]:
        """Hidden task parameters for the episode record (bond strengths, the workpiece), never for
        policies; ``{}`` on hardware."""
        world = self.context.world
        return dict(world.task_hidden()) if world is not None else {}

    def task_signals(self) -> TaskSignalsView:
        """The simulated world's task signals now; a cell without a world has none (CellError)."""
        world = self.context.world
        if world is None:
            raise CellError(f"cell '{self.name}' has no simulated world, so no task signals")
        return world.task_signals()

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
        self.context.world = None
        self._connected = False

    def __enter__(self) -> Cell:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def build_device(config: DeviceConfig, context: DeviceContext, registry: Registry | None = None) -> Device:
    """The device of ``config`` from its driver's factory (not connected); CellError names the device when
    the factory fails or builds something that is not a device of the config's kind."""
    registry = registry or default_registry()
    kind = config.kind
    try:
        dev = registry.factory(kind, config.type)(config, context)
    except Exception as exc:
        raise CellError(f"cannot build {kind} '{config.name}' (type {config.type}): {exc}") from exc
    base = _BASES.get(kind)
    if base is None or not isinstance(dev, base):
        raise CellError(f"driver '{config.type}' built a {type(dev).__name__} for {kind} '{config.name}', not a "
                        f"{base.__name__ if base is not None else 'device'}")
    return dev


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
