"""Config models of the simulated devices (type ``pybullet``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from dpaftg_ctrl.config.base import PositiveFloat
from dpaftg_ctrl.config.devices import CameraConfig, ForceSensorConfig, GripperConfig, RobotConfig

__all__ = ["PybulletCameraConfig", "PybulletForceSensorConfig", "PybulletGripperConfig", "PybulletRobotConfig"]


class PybulletRobotConfig(RobotConfig):
    type: Literal["pybullet"] = "pybullet"
    joint_stiffness: tuple[PositiveFloat, ...] = Field(
        (1000.0, 1000.0, 800.0, 800.0, 300.0, 200.0, 100.0),
        description="joint impedance stiffness (N m/rad) tracking the integrated velocity command")
    joint_damping: tuple[PositiveFloat, ...] = Field(
        (40.0, 40.0, 30.0, 30.0, 10.0, 4.0, 1.0),
        description="joint impedance damping (N m s/rad); explicit at the physics rate: keep D dt / I < 1")


class PybulletForceSensorConfig(ForceSensorConfig):
    type: Literal["pybullet"] = "pybullet"
    noise_std: float = Field(0.05, ge=0, description="white noise per force axis (N)")
    bias: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class PybulletCameraConfig(CameraConfig):
    type: Literal["pybullet"] = "pybullet"
    width: int = Field(96, gt=0)
    height: int = Field(96, gt=0)
    fov_deg: PositiveFloat = 60.0


class PybulletGripperConfig(GripperConfig):
    type: Literal["pybullet"] = "pybullet"
    max_force: PositiveFloat = Field(120.0, description="finger force limit (N); a 2F-85 class gripper gives 20-235 N")
