"""ODrive CANSimple (firmware 0.6) messages: pure encode/decode, no bus.

Standard 11-bit frames, ``arbitration_id = node_id << 5 | cmd_id`` (node 0..63, command 0..31), little-endian
payloads. Only the messages the gripper driver uses are modelled; every other command id of the protocol is
known by name (``Cmd``) so that a frame of the right node but an unhandled command is recognised, not guessed.
Positions are in turns, velocities in turns/s, currents in amperes.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import ClassVar

__all__ = [
    "AxisState",
    "CanDecodeError",
    "ClearErrors",
    "Cmd",
    "ControlMode",
    "EncoderEstimates",
    "Estop",
    "GetError",
    "Heartbeat",
    "InputMode",
    "Iq",
    "OdriveError",
    "SetAxisState",
    "SetControllerMode",
    "SetInputPos",
    "SetLimits",
    "arbitration_id",
    "decode",
    "split_id",
]


class CanDecodeError(ValueError):
    """A frame that is not a valid CANSimple message for us (size, id, remote flag)."""


class Cmd(enum.IntEnum):
    GET_VERSION = 0x000
    HEARTBEAT = 0x001
    ESTOP = 0x002
    GET_ERROR = 0x003
    RX_SDO = 0x004
    TX_SDO = 0x005
    ADDRESS = 0x006
    SET_AXIS_STATE = 0x007
    GET_ENCODER_ESTIMATES = 0x009
    SET_CONTROLLER_MODE = 0x00B
    SET_INPUT_POS = 0x00C
    SET_INPUT_VEL = 0x00D
    SET_INPUT_TORQUE = 0x00E
    SET_LIMITS = 0x00F
    SET_TRAJ_VEL_LIMIT = 0x011
    SET_TRAJ_ACCEL_LIMITS = 0x012
    SET_TRAJ_INERTIA = 0x013
    GET_IQ = 0x014
    GET_TEMPERATURE = 0x015
    REBOOT = 0x016
    GET_BUS_VOLTAGE_CURRENT = 0x017
    CLEAR_ERRORS = 0x018
    SET_ABSOLUTE_POSITION = 0x019
    SET_POS_GAIN = 0x01A
    SET_VEL_GAINS = 0x01B
    GET_TORQUES = 0x01C
    GET_POWERS = 0x01D
    ENTER_DFU_MODE = 0x01F


class AxisState(enum.IntEnum):
    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13


class ControlMode(enum.IntEnum):
    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(enum.IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


class OdriveError(enum.IntFlag):
    """ODriveError flags of firmware 0.6 (the heartbeat's axis error field)."""

    INITIALIZING = 0x1
    SYSTEM_LEVEL = 0x2
    TIMING_ERROR = 0x4
    MISSING_ESTIMATE = 0x8
    BAD_CONFIG = 0x10
    DRV_FAULT = 0x20
    MISSING_INPUT = 0x40
    DC_BUS_OVER_VOLTAGE = 0x100
    DC_BUS_UNDER_VOLTAGE = 0x200
    DC_BUS_OVER_CURRENT = 0x400
    DC_BUS_OVER_REGEN_CURRENT = 0x800
    CURRENT_LIMIT_VIOLATION = 0x1000
    MOTOR_OVER_TEMP = 0x2000
    INVERTER_OVER_TEMP = 0x4000
    VELOCITY_LIMIT_VIOLATION = 0x8000
    POSITION_LIMIT_VIOLATION = 0x10000
    WATCHDOG_TIMER_EXPIRED = 0x1000000
    ESTOP_REQUESTED = 0x2000000
    SPINOUT_DETECTED = 0x4000000
    BRAKE_RESISTOR_DISARMED = 0x8000000
    THERMISTOR_DISCONNECTED = 0x10000000
    CALIBRATION_ERROR = 0x40000000


def error_names(code: int) -> list[str]:
    known = {int(f): str(f.name) for f in OdriveError}
    return [known.get(1 << b, f"bit{b}") for b in range(32) if code & (1 << b)]


def arbitration_id(node_id: int, cmd: int) -> int:
    if not 0 <= node_id <= 0x3F or not 0 <= cmd <= 0x1F:
        raise ValueError(f"CANSimple id out of range: node {node_id}, cmd {cmd}")
    return node_id << 5 | cmd


def split_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit CANSimple arbitration id."""
    if not 0 <= arbitration_id <= 0x7FF:
        raise CanDecodeError(f"arbitration id 0x{arbitration_id:x} is not an 11-bit standard id")
    return arbitration_id >> 5, arbitration_id & 0x1F


# -- messages ---------------------------------------------------------------------------------------------
class _Message:
    cmd: ClassVar[Cmd]
    fmt: ClassVar[struct.Struct]

    def payload(self) -> bytes:
        raise NotImplementedError

    def frame(self, node_id: int) -> tuple[int, bytes]:
        return arbitration_id(node_id, self.cmd), self.payload()


@dataclass(frozen=True, slots=True)
class Heartbeat(_Message):
    """Cyclic from the ODrive: axis error flags, axis state, procedure result, trajectory done."""

    axis_error: int
    axis_state: int
    procedure_result: int = 0
    trajectory_done: bool = False
    cmd: ClassVar[Cmd] = Cmd.HEARTBEAT
    fmt: ClassVar[struct.Struct] = struct.Struct("<IBBBx")

    def payload(self) -> bytes:
        return self.fmt.pack(self.axis_error, self.axis_state, self.procedure_result, int(self.trajectory_done))

    @classmethod
    def unpack(cls, data: bytes) -> Heartbeat:
        err, state, result, done = cls.fmt.unpack(data)
        return cls(err, state, result, bool(done & 1))


@dataclass(frozen=True, slots=True)
class GetError(_Message):
    active_errors: int
    disarm_reason: int
    cmd: ClassVar[Cmd] = Cmd.GET_ERROR
    fmt: ClassVar[struct.Struct] = struct.Struct("<II")

    def payload(self) -> bytes:
        return self.fmt.pack(self.active_errors, self.disarm_reason)

    @classmethod
    def unpack(cls, data: bytes) -> GetError:
        return cls(*cls.fmt.unpack(data))


@dataclass(frozen=True, slots=True)
class EncoderEstimates(_Message):
    pos_estimate: float  # turns
    vel_estimate: float  # turns/s
    cmd: ClassVar[Cmd] = Cmd.GET_ENCODER_ESTIMATES
    fmt: ClassVar[struct.Struct] = struct.Struct("<ff")

    def payload(self) -> bytes:
        return self.fmt.pack(self.pos_estimate, self.vel_estimate)

    @classmethod
    def unpack(cls, data: bytes) -> EncoderEstimates:
        return cls(*cls.fmt.unpack(data))


@dataclass(frozen=True, slots=True)
class Iq(_Message):
    iq_setpoint: float  # A
    iq_measured: float  # A
    cmd: ClassVar[Cmd] = Cmd.GET_IQ
    fmt: ClassVar[struct.Struct] = struct.Struct("<ff")

    def payload(self) -> bytes:
        return self.fmt.pack(self.iq_setpoint, self.iq_measured)

    @classmethod
    def unpack(cls, data: bytes) -> Iq:
        return cls(*cls.fmt.unpack(data))


@dataclass(frozen=True, slots=True)
class SetAxisState(_Message):
    requested_state: int
    cmd: ClassVar[Cmd] = Cmd.SET_AXIS_STATE
    fmt: ClassVar[struct.Struct] = struct.Struct("<I")

    def payload(self) -> bytes:
        return self.fmt.pack(self.requested_state)

    @classmethod
    def unpack(cls, data: bytes) -> SetAxisState:
        return cls(*cls.fmt.unpack(data))


@dataclass(frozen=True, slots=True)
class SetControllerMode(_Message):
    control_mode: int
    input_mode: int
    cmd: ClassVar[Cmd] = Cmd.SET_CONTROLLER_MODE
    fmt: ClassVar[struct.Struct] = struct.Struct("<II")

    def payload(self) -> bytes:
        return self.fmt.pack(self.control_mode, self.input_mode)

    @classmethod
    def unpack(cls, data: bytes) -> SetControllerMode:
        return cls(*cls.fmt.unpack(data))


@dataclass(frozen=True, slots=True)
class SetInputPos(_Message):
    """Input position (turns) with feed-forwards scaled by 1/1000 on the wire (int16 rev/s and N m)."""

    input_pos: float
    vel_ff: float = 0.0
    torque_ff: float = 0.0
    cmd: ClassVar[Cmd] = Cmd.SET_INPUT_POS
    fmt: ClassVar[struct.Struct] = struct.Struct("<fhh")

    def payload(self) -> bytes:
        vel = max(-32768, min(32767, round(self.vel_ff * 1000)))
        tq = max(-32768, min(32767, round(self.torque_ff * 1000)))
        return self.fmt.pack(self.input_pos, vel, tq)

    @classmethod
    def unpack(cls, data: bytes) -> SetInputPos:
        pos, vel, tq = cls.fmt.unpack(data)
        return cls(pos, vel / 1000.0, tq / 1000.0)


@dataclass(frozen=True, slots=True)
class SetLimits(_Message):
    velocity_limit: float  # turns/s
    current_limit: float  # A
    cmd: ClassVar[Cmd] = Cmd.SET_LIMITS
    fmt: ClassVar[struct.Struct] = struct.Struct("<ff")

    def payload(self) -> bytes:
        return self.fmt.pack(self.velocity_limit, self.current_limit)

    @classmethod
    def unpack(cls, data: bytes) -> SetLimits:
        return cls(*cls.fmt.unpack(data))


@dataclass(frozen=True, slots=True)
class ClearErrors(_Message):
    identify: bool = False
    cmd: ClassVar[Cmd] = Cmd.CLEAR_ERRORS
    fmt: ClassVar[struct.Struct] = struct.Struct("<B")

    def payload(self) -> bytes:
        return self.fmt.pack(int(self.identify))

    @classmethod
    def unpack(cls, data: bytes) -> ClearErrors:
        # firmware 0.6 accepts the 1-byte form and the empty (older) form
        return cls(bool(data[0])) if data else cls(False)


@dataclass(frozen=True, slots=True)
class Estop(_Message):
    cmd: ClassVar[Cmd] = Cmd.ESTOP
    fmt: ClassVar[struct.Struct] = struct.Struct("")

    def payload(self) -> bytes:
        return b""

    @classmethod
    def unpack(cls, data: bytes) -> Estop:
        return cls()


MESSAGES: dict[int, type] = {m.cmd: m for m in (Heartbeat, GetError, EncoderEstimates, Iq, SetAxisState,
                                                 SetControllerMode, SetInputPos, SetLimits, ClearErrors, Estop)}


def decode(arbitration_id: int, data: bytes, *, is_remote: bool = False, is_extended: bool = False,
           ) -> tuple[int, _Message]:
    """(node_id, message) of a data frame; raises :class:`CanDecodeError` for anything else (a wrong size, an
    id beyond 11 bits, a non-finite float).

    Remote (RTR) frames are requests, not messages: they raise too, with ``remote`` in the text.
    """
    if is_extended:
        raise CanDecodeError(f"extended id 0x{arbitration_id:x}: CANSimple uses 11-bit ids")
    node, cmd = split_id(arbitration_id)
    if is_remote:
        raise CanDecodeError(f"remote request for cmd 0x{cmd:02x} of node {node}")
    cls = MESSAGES.get(cmd)
    if cls is None:
        raise CanDecodeError(f"cmd 0x{cmd:02x} of node {node} is not handled")
    size = cls.fmt.size
    ok = len(data) in (0, 1) if cls is ClearErrors else len(data) == size
    if not ok:
        raise CanDecodeError(f"{cls.__name__} needs {size} bytes, got {len(data)}")
    msg = cls.unpack(bytes(data))
    for name in cls.__slots__:  # float32 fields can carry NaN and inf: no position, current or limit is one
        value = getattr(msg, name)
        if isinstance(value, float) and not math.isfinite(value):
            raise CanDecodeError(f"{cls.__name__} of node {node}: {name} is {value}")
    return node, msg
