"""Driver registry: one table row per driver -- a device ``type`` name -> its config model, its device
factory and its emulator.

Built-in drivers are listed here by import string and imported only when used (validating a config imports
only the pydantic config modules, never pybullet or pyrealsense2). Third-party packages add drivers through
the entry-point group ``dpaftg.drivers``; an entry point loads to a :class:`DriverSpec`, a list of them, or a
callable returning either. A config file only ever names a registered type, never an import path.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.config.devices import KINDS, Kind
from dpaftg_ctrl.refs import Ref, resolve

if TYPE_CHECKING:
    from dpaftg_ctrl.config.devices import DeviceConfig

__all__ = ["ENTRY_POINT_GROUP", "LIMIT_ENTRY_POINT_GROUP", "DriverSpec", "Registry", "default_registry",
           "limit_class", "limit_types"]

ENTRY_POINT_GROUP = "dpaftg.drivers"


@dataclass(frozen=True)
class DriverSpec:
    """One driver: ``config``, ``factory`` and ``emulator`` are references (``dpaftg_ctrl.refs``) or the
    objects themselves.

    The factory is called as ``factory(config, context)`` and returns a connected-on-demand Device. The
    emulator, where the driver has one, is ``emulator(config, exit_stack, workdir)``: it starts an emulated
    device on loopback (entered into the stack) and returns the config pointing the driver at it
    (``dpaftg check-hw --emulate``, ``record --emulate``, ``replay --emulate``).
    """

    kind: Kind
    type: str
    config: Ref | type
    factory: Ref | Callable[..., Any]
    description: str = ""
    emulator: Ref | Callable[..., Any] | None = None


_SIM = "dpaftg_ctrl.drivers.sim"
BUILTIN_DRIVERS: tuple[DriverSpec, ...] = (
    DriverSpec("robot", "pybullet", f"{_SIM}.config:PybulletRobotConfig", f"{_SIM}.devices:PybulletRobot",
               "simulated iiwa 7 in the cell's PyBullet world"),
    DriverSpec("force_sensor", "pybullet", f"{_SIM}.config:PybulletForceSensorConfig",
               f"{_SIM}.devices:PybulletForceSensor", "simulated 6-axis F/T sensor between flange and tool"),
    DriverSpec("camera", "pybullet", f"{_SIM}.config:PybulletCameraConfig", f"{_SIM}.devices:PybulletCamera",
               "rendered camera in the PyBullet world"),
    DriverSpec("gripper", "pybullet", f"{_SIM}.config:PybulletGripperConfig",
               f"{_SIM}.devices:PybulletGripper", "simulated parallel gripper"),
    DriverSpec("robot", "kuka_fri", "dpaftg_ctrl.drivers.fri.config:KukaFriConfig",
               "dpaftg_ctrl.drivers.fri.robot:KukaFriRobot", "KUKA LBR iiwa over FRI (UDP)",
               "dpaftg_ctrl.drivers.fri.emulate:emulate_device"),
    DriverSpec("force_sensor", "ati_netft", "dpaftg_ctrl.drivers.ati.config:AtiNetFtConfig",
               "dpaftg_ctrl.drivers.ati.sensor:AtiNetFtSensor", "ATI Axia / Net F/T over RDT (UDP)",
               "dpaftg_ctrl.drivers.ati.emulator:emulate_device"),
    DriverSpec("camera", "realsense", "dpaftg_ctrl.drivers.realsense.config:RealsenseConfig",
               "dpaftg_ctrl.drivers.realsense.camera:RealsenseCamera", "Intel RealSense D4xx by serial",
               "dpaftg_ctrl.drivers.realsense.recording:emulate_device"),
    DriverSpec("gripper", "can_gripper", "dpaftg_ctrl.drivers.can_gripper.config:CanGripperConfig",
               "dpaftg_ctrl.drivers.can_gripper.gripper:CanGripper",
               "parallel gripper on an ODrive over CAN (CANSimple)",
               "dpaftg_ctrl.drivers.can_gripper.emulator:emulate_device"),
)


class Registry:
    def __init__(self, specs: Iterable[DriverSpec] = BUILTIN_DRIVERS, *, load_entry_points: bool = True) -> None:
        self._specs: dict[tuple[str, str], DriverSpec] = {}
        self.entry_point_errors: list[str] = []
        for spec in specs:
            self.register(spec)
        if load_entry_points:
            self._load_entry_points()

    def register(self, spec: DriverSpec) -> None:
        if spec.kind not in KINDS:
            raise ValueError(f"driver '{spec.type}': unknown kind '{spec.kind}' (one of {KINDS})")
        key = (spec.kind, spec.type)
        if key in self._specs and self._specs[key] != spec:
            raise ValueError(f"a {spec.kind} driver of type '{spec.type}' is already registered")
        self._specs[key] = spec

    def _load_entry_points(self) -> None:
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            try:
                obj = ep.load()
                if callable(obj) and not isinstance(obj, DriverSpec):
                    obj = obj()
                for spec in [obj] if isinstance(obj, DriverSpec) else list(obj):
                    self.register(spec)
            except Exception as exc:  # a broken plug-in must not take the built-ins down
                self.entry_point_errors.append(f"entry point {ep.name} ({ep.value}): {exc}")

    def types(self, kind: str) -> list[str]:
        return sorted(t for k, t in self._specs if k == kind)

    def spec(self, kind: str, type_: str) -> DriverSpec:
        try:
            return self._specs[(kind, type_)]
        except KeyError:
            raise KeyError(f"no {kind} driver of type '{type_}'; registered: {self.types(kind)}") from None

    def config_class(self, kind: str, type_: str) -> type[DeviceConfig]:
        return resolve(self.spec(kind, type_).config)

    def config_classes(self, kind: str) -> list[type[DeviceConfig]]:
        return [self.config_class(kind, t) for t in self.types(kind)]

    def emulator(self, kind: str, type_: str) -> Ref | Callable[..., Any] | None:
        """The driver's emulator reference (not imported), None when it has none."""
        return self.spec(kind, type_).emulator

    def factory(self, kind: str, type_: str) -> Callable[..., Any]:
        """The driver's device factory, ``factory(config, context) -> Device`` (imported now);
        ``dpaftg_ctrl.cell.build_device`` calls it and checks what it built."""
        return resolve(self.spec(kind, type_).factory)


_default: Registry | None = None
_default_lock = threading.Lock()


def default_registry() -> Registry:
    global _default
    with _default_lock:
        if _default is None:
            _default = Registry()
        return _default


# -- user limits of the safety filter --------------------------------------------------------------------
LIMIT_ENTRY_POINT_GROUP = "dpaftg.limits"


def limit_types() -> list[str]:
    """The limit types a cell file may name under ``safety.limits`` (entry points of ``dpaftg.limits``)."""
    return sorted({ep.name for ep in entry_points(group=LIMIT_ENTRY_POINT_GROUP)})


def limit_class(name: str) -> Any:
    """The class registered as limit type ``name`` (a ``dpaftg_ctrl.safety.limits.UserLimit`` subclass).

    There are no built-in user limits: the built-in rows are built by the filter from the ``safety`` keys.
    """
    for ep in entry_points(group=LIMIT_ENTRY_POINT_GROUP):
        if ep.name == name:
            return ep.load()
    raise KeyError(f"no limit type '{name}'; registered (entry points '{LIMIT_ENTRY_POINT_GROUP}'): "
                   f"{limit_types()}")
