"""The typed cell config: robots, force sensors, cameras, grippers, rates, safety limits, bus, runtime,
simulation. Loading and validating a file is ``config.cell`` (``load_cell_config``), which specialises the
device lists to the registered drivers' config classes.
"""

from __future__ import annotations

from pydantic import Field

from dpaftg_ctrl.config.base import StrictModel
from dpaftg_ctrl.config.bus import BusConfig
from dpaftg_ctrl.config.devices import CameraConfig, DeviceConfig, ForceSensorConfig, GripperConfig, RobotConfig
from dpaftg_ctrl.config.rates import RatesConfig
from dpaftg_ctrl.config.runtime import RuntimeConfig
from dpaftg_ctrl.config.safety import SafetyConfig
from dpaftg_ctrl.config.simulation import SimulationConfig

__all__ = ["CellConfig"]


class CellConfig(StrictModel):
    """Typed cell config. Device lists hold the drivers' own config classes (subclasses of the bases)."""

    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_\-]*$")
    description: str = ""
    rates: RatesConfig = Field(default_factory=RatesConfig)
    robots: tuple[RobotConfig, ...]
    force_sensors: tuple[ForceSensorConfig, ...] = ()
    cameras: tuple[CameraConfig, ...] = ()
    grippers: tuple[GripperConfig, ...] = ()
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    bus: BusConfig = Field(default_factory=BusConfig)
    runtime: RuntimeConfig = Field(default_factory=RuntimeConfig)
    simulation: SimulationConfig | None = None

    # -- convenience ------------------------------------------------------------------------------
    def devices(self) -> list[DeviceConfig]:
        return [*self.robots, *self.force_sensors, *self.cameras, *self.grippers]

    def robot(self, name: str) -> RobotConfig:
        for r in self.robots:
            if r.name == name:
                return r
        raise KeyError(f"no robot named '{name}' in cell '{self.name}'")

    @property
    def robot_names(self) -> list[str]:
        return [r.name for r in self.robots]

    @property
    def is_simulated(self) -> bool:
        return any(d.type == "pybullet" for d in self.devices())
