"""Base config models of the four device kinds. Drivers subclass them with ``type: Literal[...]``.

A device entry in a cell file names a registered ``type``; the registry maps it to the driver's config class
(a subclass of one of these), which validates the whole entry, unknown keys refused.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Literal

from pydantic import Field

from dpaftg_ctrl.config.base import Pose, PositiveFloat, StrictModel

if TYPE_CHECKING:
    from dpaftg_ctrl.robot_model import RobotModel

__all__ = ["DEVICE_SECTIONS", "KINDS", "CameraConfig", "DeviceConfig", "ForceSensorConfig", "GripperConfig", "Kind",
           "RobotConfig"]

NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_]*$"

Kind = Literal["robot", "force_sensor", "camera", "gripper"]
# the four device sections of a cell file and the kind each holds, in the order a cell builds and opens them
DEVICE_SECTIONS: dict[str, Kind] = {"robots": "robot", "force_sensors": "force_sensor", "cameras": "camera",
                                    "grippers": "gripper"}
KINDS: tuple[Kind, ...] = tuple(DEVICE_SECTIONS.values())


class DeviceConfig(StrictModel):
    kind: ClassVar[str] = "device"
    name: str = Field(pattern=NAME_PATTERN, description="unique name of the device in the cell")
    type: str = Field(description="registered driver type, e.g. pybullet, kuka_fri")


class RobotConfig(DeviceConfig):
    kind: ClassVar[str] = "robot"
    model: str = Field("iiwa7", description="packaged robot model (URDF) name")
    base_pose: Pose = Field(default_factory=Pose, description="world <- robot base")
    tool_frame: str = Field("iiwa_flange", description="frame of the tool point in the robot model")
    initial_q: tuple[float, ...] | None = Field(None, description="start / home configuration (rad)")

    def robot_model(self, *, placed: bool = True) -> RobotModel:
        """A new kinematic model of this robot (its own Pinocchio data): at ``base_pose`` in the world, or
        with ``placed=False`` in its own base frame (for what reads only joints: dof, limits, frame names)."""
        from dpaftg_ctrl.robot_model import RobotModel

        return RobotModel(self.base_pose.matrix() if placed else None, name=self.model)


class ForceSensorConfig(DeviceConfig):
    kind: ClassVar[str] = "force_sensor"
    robot: str = Field(description="robot the sensor is mounted on")
    frame: str = Field("ft_sensor", description="measurement frame in the robot model")
    rate_hz: PositiveFloat = 1000.0


class CameraConfig(DeviceConfig):
    kind: ClassVar[str] = "camera"
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    fps: PositiveFloat = 30.0
    mount: str = Field("world", description="'world' or the name of the robot whose flange carries it")
    pose: Pose = Field(default_factory=Pose, description="camera pose in the mount frame (z forward)")
    depth: bool = False


class GripperConfig(DeviceConfig):
    kind: ClassVar[str] = "gripper"
    robot: str = Field(description="robot the gripper is mounted on")
    max_width: PositiveFloat = Field(0.085, description="largest opening (m)")
