"""The FRI monitoring and command messages: typed dataclasses (``message_types``, re-exported here) and their
protobuf encoding, per FRI version.

Field numbers and types follow KUKA's ``FRIMessages.proto`` as generated for nanopb 0.2.8 in the FRI client
SDK (1.x: ``FRIMessages.pb.c`` of 2017; 2.5: that of 2019), written here from those facts:

=====================================  ======  ==========================================================
message / field                        number  notes
=====================================  ======  ==========================================================
FRIMonitoringMessage.header            1       MessageHeader, required
  .robotInfo / .monitorData            2 / 3
  .connectionInfo / .ipoData           4 / 5
  .requestedTransformations            6       (not used here: skipped on decode)
  .endOfMessageData                    15      MessageEndOf; gone in 2.7 (skipped on decode)
FRICommandMessage.header / .commandData 1 / 2
MessageHeader.messageIdentifier        1       uint32; 0x245142 monitoring, 0x34001 command
  .sequenceCounter / .reflectedSeq...  2 / 3   uint32, all three required
RobotInfo.numberOfJoints / safetyState 1 / 2   int32 / enum
  .driveState                          5       repeated enum, one key per joint
  .operationMode / .controlMode        6 / 7   enum
MessageMonitorData.measuredJointPos.   1       JointValues
  .measuredTorque                      2       JointValues
  .commandedJointPosition              3       JointValues, FRI 1.x only
  .commandedTorque / .externalTorque   4 / 5   JointValues
  .readIORequest                       8       (skipped)
  .measuredCartesianPose / redundancy  9 / 10  2.x (skipped)
  .timestamp                           15      TimeStamp{sec 1, nanosec 2} (uint32, required)
ConnectionInfo.sessionState / quality  1 / 2   enums, required
  .sendPeriod / .receiveMultiplier     3 / 4   uint32 (ms / count)
MessageIpoData.jointPosition           1       JointValues
  .cartesianPose / redundancyInfo      2 / 3   2.x (skipped)
  .clientCommandMode / overlayType     10 / 11 enums
  .trackingPerformance                 12      double
MessageCommandData.jointPosition       1       JointValues
  .cartesianWrenchFeedForward          2       CartesianVector{element 1: repeated double, packed}
  .jointTorque                         3       JointValues
  .cartesianPose                       6       QuaternionTransformation{name 1, element 2 packed, ts 3}; 2.x
JointValues.value                      1       repeated double, one key 0x09 per joint (not packed)
=====================================  ======  ==========================================================

Encoding follows the SDK: fields in ascending number, required fields always written (zero included), joint
arrays unpacked with exactly ``dof`` (7) values, fixed-size double arrays packed. Decoding accepts packed or
unpacked arrays and skips unknown fields. 2.7's ``externalForce`` (monitoring data) is not decoded: its field
number could not be verified from the SDK sources available here, so it is skipped like any unknown field.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Sequence

from dpaftg_ctrl.drivers.fri import wire
from dpaftg_ctrl.drivers.fri.message_types import (
    COMMAND_MESSAGE_ID,
    DEFAULT_DOF,
    MAX_DATAGRAM,
    MAX_JOINT_ANGLE,
    MAX_JOINT_TORQUE,
    MAX_RECEIVE_MULTIPLIER,
    MAX_SEND_PERIOD_MS,
    MONITORING_MESSAGE_ID,
    ClientCommandMode,
    CommandData,
    CommandMessage,
    ConnectionInfo,
    ConnectionQuality,
    ControlMode,
    DecodeError,
    DriveState,
    FriVersion,
    IpoData,
    Joints,
    MessageHeader,
    MonitorData,
    MonitoringMessage,
    OperationMode,
    OverlayType,
    RobotInfo,
    SafetyState,
    SessionState,
    VersionTraits,
    traits,
)
from dpaftg_ctrl.drivers.fri.wire import WireError

__all__ = [
    "COMMAND_MESSAGE_ID",
    "MAX_DATAGRAM",
    "MAX_JOINT_ANGLE",
    "MAX_JOINT_TORQUE",
    "MAX_RECEIVE_MULTIPLIER",
    "MAX_SEND_PERIOD_MS",
    "MONITORING_MESSAGE_ID",
    "ClientCommandMode",
    "CommandData",
    "CommandMessage",
    "ConnectionInfo",
    "ConnectionQuality",
    "ControlMode",
    "DecodeError",
    "DriveState",
    "FriVersion",
    "IpoData",
    "MessageHeader",
    "MonitorData",
    "MonitoringMessage",
    "OperationMode",
    "OverlayType",
    "RobotInfo",
    "SafetyState",
    "SessionState",
    "VersionTraits",
    "decode_command",
    "decode_monitoring",
    "encode_command",
    "encode_monitoring",
    "traits",
]


# -- encoding -------------------------------------------------------------------------------------------

def _joints(values: Sequence[float], dof: int, name: str) -> bytes:
    if len(values) != dof:
        raise ValueError(f"{name}: expected {dof} joint values, got {len(values)}")
    interleaved: list[float] = []
    for v in values:
        interleaved += (0x09, float(v))  # one key (field 1, fixed64) per joint, as the SDK writes it
    return _unpacked_joints_struct(dof).pack(*interleaved)


def _header(h: MessageHeader) -> bytes:
    return (wire.field_varint(1, h.message_identifier) + wire.field_varint(2, h.sequence_counter)
            + wire.field_varint(3, h.reflected_sequence_counter))


def _robot_info(r: RobotInfo) -> bytes:
    out = b""
    if r.number_of_joints is not None:
        out += wire.field_varint(1, r.number_of_joints)
    if r.safety_state is not None:
        out += wire.field_varint(2, r.safety_state)
    out += b"".join(wire.field_varint(5, d) for d in r.drive_state)
    if r.operation_mode is not None:
        out += wire.field_varint(6, r.operation_mode)
    if r.control_mode is not None:
        out += wire.field_varint(7, r.control_mode)
    return out


def _monitor_data(m: MonitorData, t: VersionTraits, dof: int) -> bytes:
    out = b""
    for number, values, name in ((1, m.measured_joint_position, "measuredJointPosition"),
                                 (2, m.measured_torque, "measuredTorque"),
                                 (3, m.commanded_joint_position, "commandedJointPosition"),
                                 (4, m.commanded_torque, "commandedTorque"),
                                 (5, m.external_torque, "externalTorque")):
        if values is None:
            continue
        if number == 3 and not t.commanded_joint_position:
            raise ValueError(f"FRI {t.version} has no commandedJointPosition in the monitoring data")
        out += wire.field_bytes(number, _joints(values, dof, name))
    if m.timestamp is not None:
        out += wire.field_bytes(15, wire.field_varint(1, m.timestamp[0]) + wire.field_varint(2, m.timestamp[1]))
    return out


def _connection_info(c: ConnectionInfo) -> bytes:
    out = wire.field_varint(1, c.session_state) + wire.field_varint(2, c.quality)
    if c.send_period_ms is not None:
        out += wire.field_varint(3, c.send_period_ms)
    if c.receive_multiplier is not None:
        out += wire.field_varint(4, c.receive_multiplier)
    return out


def _ipo_data(i: IpoData, t: VersionTraits, dof: int) -> bytes:
    out = b""
    if i.joint_position is not None:
        out += wire.field_bytes(1, _joints(i.joint_position, dof, "ipo jointPosition"))
    if i.client_command_mode is not None:
        if i.client_command_mode == ClientCommandMode.CARTESIAN_POSE and not t.cartesian_pose_command:
            raise ValueError(f"FRI {t.version} has no CARTESIAN_POSE client command mode")
        out += wire.field_varint(10, i.client_command_mode)
    if i.overlay_type is not None:
        out += wire.field_varint(11, i.overlay_type)
    if i.tracking_performance is not None:
        out += wire.field_double(12, i.tracking_performance)
    return out


def encode_monitoring(msg: MonitoringMessage, version: str = "1", dof: int = DEFAULT_DOF) -> bytes:
    """The protobuf bytes of a monitoring message (without 2.7 framing; see ``framing``)."""
    t = traits(version)
    out = wire.field_bytes(1, _header(msg.header))
    if msg.robot_info is not None:
        out += wire.field_bytes(2, _robot_info(msg.robot_info))
    if msg.monitor_data is not None:
        out += wire.field_bytes(3, _monitor_data(msg.monitor_data, t, dof))
    if msg.connection_info is not None:
        out += wire.field_bytes(4, _connection_info(msg.connection_info))
    if msg.ipo_data is not None:
        out += wire.field_bytes(5, _ipo_data(msg.ipo_data, t, dof))
    return out


def encode_command(msg: CommandMessage, version: str = "1", dof: int = DEFAULT_DOF) -> bytes:
    """The protobuf bytes of a command message (without 2.7 framing)."""
    t = traits(version)
    out = wire.field_bytes(1, _header(msg.header))
    c = msg.command_data
    if c is not None:
        body = b""
        if c.joint_position is not None:
            body += wire.field_bytes(1, _joints(c.joint_position, dof, "command jointPosition"))
        if c.wrench is not None:
            if len(c.wrench) != 6:
                raise ValueError(f"cartesianWrenchFeedForward: expected 6 values, got {len(c.wrench)}")
            body += wire.field_bytes(2, wire.field_packed_doubles(1, c.wrench))
        if c.joint_torque is not None:
            body += wire.field_bytes(3, _joints(c.joint_torque, dof, "command jointTorque"))
        if c.cartesian_pose is not None:
            if not t.cartesian_pose_command:
                raise ValueError(f"FRI {t.version} has no Cartesian pose command")
            if len(c.cartesian_pose) != 7:
                raise ValueError(f"cartesianPose: expected 7 values, got {len(c.cartesian_pose)}")
            pose = (wire.field_bytes(1, c.cartesian_pose_name.encode()) +
                    wire.field_packed_doubles(2, c.cartesian_pose))
            body += wire.field_bytes(6, pose)
        out += wire.field_bytes(2, body)
    return out


# -- decoding -------------------------------------------------------------------------------------------

_ENUM_MEMBERS: dict[type, dict[int, enum.IntEnum]] = {}


def _enum(cls: type[enum.IntEnum], value: int, name: str) -> enum.IntEnum:
    members = _ENUM_MEMBERS.get(cls)
    if members is None:
        members = _ENUM_MEMBERS[cls] = {int(m): m for m in cls}
    member = members.get(value)  # the common case: a small non-negative varint
    if member is not None:
        return member
    try:
        return cls(wire.to_int32(value))
    except ValueError:
        raise DecodeError(f"{name}: {value} is not a {cls.__name__}") from None


_UNPACKED_JOINTS: dict[int, struct.Struct] = {}


def _unpacked_joints_struct(dof: int) -> struct.Struct:
    if dof not in _UNPACKED_JOINTS:
        _UNPACKED_JOINTS[dof] = struct.Struct("<" + "Bd" * dof)
    return _UNPACKED_JOINTS[dof]


def _decode_joints(payload: bytes, dof: int, name: str, bound: float = MAX_JOINT_ANGLE) -> Joints:
    """``dof`` joint values, each finite and within +-``bound``."""
    layout = _unpacked_joints_struct(dof)
    if len(payload) == layout.size and payload[::9] == b"\x09" * dof:
        values = list(layout.unpack(payload)[1::2])  # the SDK's layout: key 0x09 + 8 bytes, per joint
    else:  # anything else a proto decoder accepts: packed, mixed, with unknown fields
        values = []
        for number, wt, value in wire.iter_fields(payload):
            if number == 1:
                values.extend(wire.doubles_from(wt, value))
    if len(values) != dof:
        raise DecodeError(f"{name}: expected {dof} joint values, got {len(values)}")
    if not all(-bound <= v <= bound for v in values):  # (NaN fails every comparison)
        bad = next(v for v in values if not -bound <= v <= bound)
        raise DecodeError(f"{name}: joint value {bad} is not finite or beyond +-{bound:g}")
    return tuple(values)


def _decode_header(payload: bytes) -> MessageHeader:
    got: dict[int, int] = {}
    for number, wt, value in wire.iter_fields(payload):
        if number in (1, 2, 3):
            if wt != wire.VARINT:
                raise DecodeError(f"header field {number}: wire type {wt}, expected varint")
            got[number] = int(value) & 0xFFFFFFFF  # type: ignore[arg-type]
    missing = {1, 2, 3} - set(got)
    if missing:
        raise DecodeError(f"header: required field(s) {sorted(missing)} missing")
    return MessageHeader(got[1], got[2], got[3])


def _varint(number: int, wt: int, value: wire.FieldValue, where: str) -> int:
    if wt != wire.VARINT:
        raise DecodeError(f"{where} field {number}: wire type {wt}, expected varint")
    return int(value)  # type: ignore[arg-type]


def _sub(number: int, wt: int, value: wire.FieldValue, where: str) -> bytes:
    if wt != wire.LENGTH_DELIMITED:
        raise DecodeError(f"{where} field {number}: wire type {wt}, expected a sub-message")
    assert isinstance(value, bytes)
    return value


def _decode_robot_info(payload: bytes) -> RobotInfo:
    kw: dict = {}
    drives: list[DriveState] = []
    for number, wt, value in wire.iter_fields(payload):
        if number == 1:
            kw["number_of_joints"] = wire.to_int32(_varint(number, wt, value, "robotInfo"))
        elif number == 2:
            kw["safety_state"] = _enum(SafetyState, _varint(number, wt, value, "robotInfo"), "safetyState")
        elif number == 5:
            if wt == wire.LENGTH_DELIMITED:  # packed enums: accepted like any proto decoder does
                pos, data = 0, _sub(number, wt, value, "robotInfo")
                while pos < len(data):
                    v, pos = wire.decode_varint(data, pos)
                    drives.append(_enum(DriveState, v, "driveState"))  # type: ignore[arg-type]
            else:
                drives.append(_enum(DriveState, _varint(number, wt, value, "robotInfo"), "driveState"))  # type: ignore[arg-type]
        elif number == 6:
            kw["operation_mode"] = _enum(OperationMode, _varint(number, wt, value, "robotInfo"), "operationMode")
        elif number == 7:
            kw["control_mode"] = _enum(ControlMode, _varint(number, wt, value, "robotInfo"), "controlMode")
    return RobotInfo(drive_state=tuple(drives), **kw)


_MONITOR_JOINTS = {1: "measured_joint_position", 2: "measured_torque", 3: "commanded_joint_position",
                   4: "commanded_torque", 5: "external_torque"}
_MONITOR_BOUNDS = {1: MAX_JOINT_ANGLE, 2: MAX_JOINT_TORQUE, 3: MAX_JOINT_ANGLE, 4: MAX_JOINT_TORQUE,
                   5: MAX_JOINT_TORQUE}


def _decode_monitor_data(payload: bytes, t: VersionTraits, dof: int) -> MonitorData:
    kw: dict = {}
    for number, wt, value in wire.iter_fields(payload):
        if number in _MONITOR_JOINTS and (number != 3 or t.commanded_joint_position):
            name = _MONITOR_JOINTS[number]
            kw[name] = _decode_joints(_sub(number, wt, value, "monitorData"), dof, name, _MONITOR_BOUNDS[number])
        elif number == 15:
            got: dict[int, int] = {}
            for n, w, v in wire.iter_fields(_sub(number, wt, value, "monitorData")):
                if n in (1, 2):
                    got[n] = _varint(n, w, v, "timestamp") & 0xFFFFFFFF
            if set(got) != {1, 2}:
                raise DecodeError("timestamp: sec and nanosec are required")
            if got[2] >= 1_000_000_000:
                raise DecodeError(f"timestamp: nanosec {got[2]} is not below 1e9")
            kw["timestamp"] = (got[1], got[2])
    return MonitorData(**kw)


def _decode_connection_info(payload: bytes) -> ConnectionInfo:
    kw: dict = {}
    for number, wt, value in wire.iter_fields(payload):
        if number == 1:
            kw["session_state"] = _enum(SessionState, _varint(number, wt, value, "connectionInfo"), "sessionState")
        elif number == 2:
            kw["quality"] = _enum(ConnectionQuality, _varint(number, wt, value, "connectionInfo"), "quality")
        elif number == 3:
            kw["send_period_ms"] = _varint(number, wt, value, "connectionInfo") & 0xFFFFFFFF
            if kw["send_period_ms"] > MAX_SEND_PERIOD_MS:  # the integrator would step this far at once
                raise DecodeError(f"connectionInfo: sendPeriod {kw['send_period_ms']} ms beyond "
                                  f"{MAX_SEND_PERIOD_MS} ms")
        elif number == 4:
            kw["receive_multiplier"] = _varint(number, wt, value, "connectionInfo") & 0xFFFFFFFF
            if kw["receive_multiplier"] > MAX_RECEIVE_MULTIPLIER:
                raise DecodeError(f"connectionInfo: receiveMultiplier {kw['receive_multiplier']} beyond "
                                  f"{MAX_RECEIVE_MULTIPLIER}")
    if "session_state" not in kw or "quality" not in kw:
        raise DecodeError("connectionInfo: sessionState and quality are required")
    return ConnectionInfo(**kw)


def _decode_ipo_data(payload: bytes, dof: int) -> IpoData:
    kw: dict = {}
    for number, wt, value in wire.iter_fields(payload):
        if number == 1:
            kw["joint_position"] = _decode_joints(_sub(number, wt, value, "ipoData"), dof, "ipo jointPosition")
        elif number == 10:
            kw["client_command_mode"] = _enum(ClientCommandMode, _varint(number, wt, value, "ipoData"),
                                              "clientCommandMode")
        elif number == 11:
            kw["overlay_type"] = _enum(OverlayType, _varint(number, wt, value, "ipoData"), "overlayType")
        elif number == 12:
            if wt != wire.FIXED64:
                raise DecodeError(f"trackingPerformance: wire type {wt}, expected fixed64")
            tp = struct.unpack("<d", value)[0]  # type: ignore[arg-type]
            if not math.isfinite(tp):
                raise DecodeError(f"trackingPerformance {tp} is not finite")
            kw["tracking_performance"] = tp
    return IpoData(**kw)


# robotInfo and connectionInfo are byte-identical from one monitoring message to the next (they change with
# the session state, the quality, a drive): one-entry caches keyed by the sub-message's bytes skip their decode
# (decoding is a pure function of those bytes; a failed decode is never cached)
_ROBOT_INFO: list = [None]
_CONNECTION_INFO: list = [None]


def _cached(cache: list, decode, payload: bytes):
    entry = cache[0]
    if entry is not None and entry[0] == payload:
        return entry[1]
    value = decode(payload)
    cache[0] = (payload, value)  # one tuple, replaced whole: safe for concurrent readers
    return value


def decode_monitoring(payload: bytes, version: str = "1", dof: int = DEFAULT_DOF) -> MonitoringMessage:
    """Decode the protobuf bytes of a monitoring message. Raises :class:`DecodeError` (any fault)."""
    t = traits(version)
    try:
        kw: dict = {}
        for number, wt, value in wire.iter_fields(payload):
            if number == 1:
                kw["header"] = _decode_header(_sub(number, wt, value, "message"))
            elif number == 2:
                kw["robot_info"] = _cached(_ROBOT_INFO, _decode_robot_info, _sub(number, wt, value, "message"))
            elif number == 3:
                kw["monitor_data"] = _decode_monitor_data(_sub(number, wt, value, "message"), t, dof)
            elif number == 4:
                kw["connection_info"] = _cached(_CONNECTION_INFO, _decode_connection_info,
                                                _sub(number, wt, value, "message"))
            elif number == 5:
                kw["ipo_data"] = _decode_ipo_data(_sub(number, wt, value, "message"), dof)
    except WireError as exc:
        raise DecodeError(f"monitoring message: {exc}") from None
    if "header" not in kw:
        raise DecodeError("monitoring message: required header missing")
    return MonitoringMessage(**kw)


def _decode_command_data(payload: bytes, t: VersionTraits, dof: int) -> CommandData:
    kw: dict = {}
    for number, wt, value in wire.iter_fields(payload):
        if number == 1:
            kw["joint_position"] = _decode_joints(_sub(number, wt, value, "commandData"), dof, "jointPosition")
        elif number == 2:
            elements: list[float] = []
            for n, w, v in wire.iter_fields(_sub(number, wt, value, "commandData")):
                if n == 1:
                    elements.extend(wire.doubles_from(w, v))
            if len(elements) != 6:
                raise DecodeError(f"cartesianWrenchFeedForward: expected 6 values, got {len(elements)}")
            if not all(map(math.isfinite, elements)):
                raise DecodeError(f"cartesianWrenchFeedForward: non-finite value in {elements}")
            kw["wrench"] = tuple(elements)
        elif number == 3:
            kw["joint_torque"] = _decode_joints(_sub(number, wt, value, "commandData"), dof, "jointTorque",
                                                MAX_JOINT_TORQUE)
        elif number == 6 and t.cartesian_pose_command:
            elements = []
            name = ""
            for n, w, v in wire.iter_fields(_sub(number, wt, value, "commandData")):
                if n == 1:
                    name = _sub(n, w, v, "cartesianPose").decode("utf-8", errors="replace")
                elif n == 2:
                    elements.extend(wire.doubles_from(w, v))
            if len(elements) != 7:
                raise DecodeError(f"cartesianPose: expected 7 values, got {len(elements)}")
            if not all(map(math.isfinite, elements)):
                raise DecodeError(f"cartesianPose: non-finite value in {elements}")
            kw["cartesian_pose"] = tuple(elements)
            kw["cartesian_pose_name"] = name
    return CommandData(**kw)


def decode_command(payload: bytes, version: str = "1", dof: int = DEFAULT_DOF) -> CommandMessage:
    """Decode the protobuf bytes of a command message. Raises :class:`DecodeError` (any fault)."""
    t = traits(version)
    try:
        header: MessageHeader | None = None
        data: CommandData | None = None
        for number, wt, value in wire.iter_fields(payload):
            if number == 1:
                header = _decode_header(_sub(number, wt, value, "message"))
            elif number == 2:
                data = _decode_command_data(_sub(number, wt, value, "message"), t, dof)
    except WireError as exc:
        raise DecodeError(f"command message: {exc}") from None
    if header is None:
        raise DecodeError("command message: required header missing")
    return CommandMessage(header, data)
