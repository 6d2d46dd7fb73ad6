"""The FRI messages' types: identifiers, plausibility bounds, enums, version traits and the dataclasses of
the monitoring and command messages (their encoding: ``drivers/fri/messages.py``, which re-exports these)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Literal

__all__ = ["COMMAND_MESSAGE_ID", "DEFAULT_DOF", "MAX_DATAGRAM", "MAX_JOINT_ANGLE", "MAX_JOINT_TORQUE",
           "MAX_RECEIVE_MULTIPLIER", "MAX_SEND_PERIOD_MS", "MONITORING_MESSAGE_ID", "ClientCommandMode", "CommandData",
           "CommandMessage", "ConnectionInfo", "ConnectionQuality", "ControlMode", "DecodeError", "DriveState",
           "FriVersion", "IpoData", "Joints", "MessageHeader", "MonitorData", "MonitoringMessage", "OperationMode",
           "OverlayType", "RobotInfo", "SafetyState", "SessionState", "VersionTraits", "traits"]

MONITORING_MESSAGE_ID = 0x245142
COMMAND_MESSAGE_ID = 0x34001
MAX_DATAGRAM = 1500
DEFAULT_DOF = 7
# Plausibility bounds of decoded values (a value beyond them is refused, never clipped): joint angles of an
# LBR are within +-175 deg, its torques within a few hundred N m; the FRI send period is 1-100 ms.
MAX_JOINT_ANGLE = 2 * math.pi
MAX_JOINT_TORQUE = 1e4
MAX_SEND_PERIOD_MS = 100
MAX_RECEIVE_MULTIPLIER = 100

FriVersion = Literal["1", "2.5", "2.7"]


class DecodeError(ValueError):
    """A datagram that is not a usable FRI message (bad wire format, missing required field, bad value)."""


class SessionState(enum.IntEnum):
    IDLE = 0
    MONITORING_WAIT = 1
    MONITORING_READY = 2
    COMMANDING_WAIT = 3
    COMMANDING_ACTIVE = 4


class ConnectionQuality(enum.IntEnum):
    POOR = 0
    FAIR = 1
    GOOD = 2
    EXCELLENT = 3


class SafetyState(enum.IntEnum):
    NORMAL_OPERATION = 0
    SAFETY_STOP_LEVEL_0 = 1
    SAFETY_STOP_LEVEL_1 = 2
    SAFETY_STOP_LEVEL_2 = 3


class OperationMode(enum.IntEnum):
    TEST_MODE_1 = 0
    TEST_MODE_2 = 1
    AUTOMATIC_MODE = 2


class DriveState(enum.IntEnum):
    OFF = 0
    TRANSITIONING = 1
    ACTIVE = 2


class ControlMode(enum.IntEnum):
    POSITION_CONTROLMODE = 0
    CARTESIAN_IMPEDANCE_CONTROLMODE = 1
    JOINT_IMPEDANCE_CONTROLMODE = 2
    NO_CONTROLMODE = 3


class ClientCommandMode(enum.IntEnum):
    NO_COMMAND_MODE = 0
    JOINT_POSITION = 1  # "POSITION" in FRI 1.x: same value
    WRENCH = 2
    TORQUE = 3
    CARTESIAN_POSE = 4  # FRI 2.x only


class OverlayType(enum.IntEnum):
    NO_OVERLAY = 0
    JOINT = 1
    CARTESIAN = 2


@dataclass(frozen=True)
class VersionTraits:
    version: FriVersion
    commanded_joint_position: bool  # monitorData field 3 exists (1.x)
    cartesian_pose_command: bool  # CARTESIAN_POSE client command mode, commandData field 6 (2.x)
    framed: bool  # [u32 length][payload][u32 CRC-32] around every datagram (2.7)


_TRAITS: dict[str, VersionTraits] = {
    "1": VersionTraits("1", commanded_joint_position=True, cartesian_pose_command=False, framed=False),
    "2.5": VersionTraits("2.5", commanded_joint_position=False, cartesian_pose_command=True, framed=False),
    "2.7": VersionTraits("2.7", commanded_joint_position=False, cartesian_pose_command=True, framed=True),
}


def traits(version: str) -> VersionTraits:
    try:
        return _TRAITS[version]
    except KeyError:
        raise ValueError(f"unknown FRI version '{version}'; known: {sorted(_TRAITS)}") from None


# -- dataclasses ----------------------------------------------------------------------------------------

Joints = tuple[float, ...]


@dataclass(frozen=True)
class MessageHeader:
    message_identifier: int
    sequence_counter: int
    reflected_sequence_counter: int = 0


@dataclass(frozen=True)
class RobotInfo:
    number_of_joints: int | None = None
    safety_state: SafetyState | None = None
    drive_state: tuple[DriveState, ...] = ()
    operation_mode: OperationMode | None = None
    control_mode: ControlMode | None = None


@dataclass(frozen=True)
class MonitorData:
    measured_joint_position: Joints | None = None
    measured_torque: Joints | None = None
    commanded_joint_position: Joints | None = None  # FRI 1.x only
    commanded_torque: Joints | None = None
    external_torque: Joints | None = None
    timestamp: tuple[int, int] | None = None  # (sec, nanosec) of the controller

    @property
    def time(self) -> float | None:
        return None if self.timestamp is None else self.timestamp[0] + 1e-9 * self.timestamp[1]


@dataclass(frozen=True)
class ConnectionInfo:
    session_state: SessionState
    quality: ConnectionQuality
    send_period_ms: int | None = None
    receive_multiplier: int | None = None


@dataclass(frozen=True)
class IpoData:
    joint_position: Joints | None = None
    client_command_mode: ClientCommandMode | None = None
    overlay_type: OverlayType | None = None
    tracking_performance: float | None = None


@dataclass(frozen=True)
class MonitoringMessage:
    header: MessageHeader
    robot_info: RobotInfo | None = None
    monitor_data: MonitorData | None = None
    connection_info: ConnectionInfo | None = None
    ipo_data: IpoData | None = None


@dataclass(frozen=True)
class CommandData:
    joint_position: Joints | None = None
    wrench: tuple[float, ...] | None = None  # cartesianWrenchFeedForward, 6 values
    joint_torque: Joints | None = None
    cartesian_pose: tuple[float, ...] | None = None  # x y z qw qx qy qz (2.x)
    cartesian_pose_name: str = ""


@dataclass(frozen=True)
class CommandMessage:
    header: MessageHeader
    command_data: CommandData | None = field(default=None)
