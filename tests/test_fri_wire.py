"""FRI wire codec: protobuf primitives against hand-computed bytes, message round trips, 2.7 framing."""

from __future__ import annotations

import dataclasses
import math
import struct
import zlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dpaftg_ctrl.drivers.fri import wire
from dpaftg_ctrl.drivers.fri.framing import FramingError, frame, pack_datagram, unframe, unpack_datagram
from dpaftg_ctrl.drivers.fri.messages import (
    COMMAND_MESSAGE_ID,
    MONITORING_MESSAGE_ID,
    CommandData,
    CommandMessage,
    ConnectionInfo,
    ConnectionQuality,
    DecodeError,
    DriveState,
    IpoData,
    MessageHeader,
    MonitorData,
    MonitoringMessage,
    RobotInfo,
    SafetyState,
    SessionState,
    decode_command,
    decode_monitoring,
    encode_command,
    encode_monitoring,
)

D1 = struct.pack("<d", 1.0)
D0 = struct.pack("<d", 0.0)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
angle = st.floats(-2 * math.pi, 2 * math.pi, width=64)  # the decoder refuses joint angles beyond +-2 pi
joints = st.tuples(*[angle] * 7)
u32 = st.integers(0, 2**32 - 1)


# -- primitives ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("value", "encoded"), [
    (0, b"\x00"), (1, b"\x01"), (127, b"\x7f"), (128, b"\x80\x01"), (300, b"\xac\x02"),
    (0x245142, b"\xc2\xa2\x91\x01"),  # the monitoring message identifier
    (0x34001, b"\x81\x80\x0d"),  # the command message identifier
    (-1, b"\xff" * 9 + b"\x01"),  # a negative int32 / enum: ten bytes, two's complement
])
def test_varint_matches_hand_computed_bytes(value, encoded):
    assert wire.encode_varint(value) == encoded
    decoded, end = wire.decode_varint(encoded, 0)
    assert end == len(encoded)
    assert wire.to_int32(decoded) == value


@given(st.integers(0, 2**64 - 1))
def test_varint_round_trip(value):
    data = wire.encode_varint(value) + b"\x55"
    assert wire.decode_varint(data, 0) == (value, len(data) - 1)


def test_truncated_and_overlong_varints_are_refused():
    with pytest.raises(wire.WireError):
        wire.decode_varint(b"\x80\x80", 0)
    with pytest.raises(wire.WireError):
        wire.decode_varint(b"\xff" * 11, 0)


def test_field_keys_and_repeated_doubles():
    assert wire.field_varint(1, 150) == b"\x08\x96\x01"
    assert wire.field_double(12, 1.0) == b"\x61" + D1  # (12 << 3) | 1
    assert wire.field_unpacked_doubles(1, [1.0, 0.0]) == b"\x09" + D1 + b"\x09" + D0
    assert wire.field_packed_doubles(1, [1.0, 0.0]) == b"\x0a\x10" + D1 + D0
    fields = list(wire.iter_fields(b"\x0a\x10" + D1 + D0 + b"\x09" + D1))
    assert [wire.doubles_from(wt, v) for _, wt, v in fields] == [[1.0, 0.0], [1.0]]


def test_iter_fields_refuses_lengths_past_the_end_and_groups():
    with pytest.raises(wire.WireError):
        list(wire.iter_fields(b"\x0a\x05abc"))
    with pytest.raises(wire.WireError):
        list(wire.iter_fields(b"\x0b"))  # wire type 3 (start group)
    with pytest.raises(wire.WireError):
        list(wire.iter_fields(b"\x09\x00\x00"))


# -- messages -----------------------------------------------------------------------------------------------

def test_command_message_matches_hand_computed_bytes():
    msg = CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, 5, 7), CommandData(joint_position=(1.0,) + (0.0,) * 6))
    header = b"\x08\x81\x80\x0d" + b"\x10\x05" + b"\x18\x07"
    joint_values = b"\x09" + D1 + (b"\x09" + D0) * 6  # not packed: one key 0x09 per joint, 63 bytes
    expected = b"\x0a\x08" + header + b"\x12\x41" + b"\x0a\x3f" + joint_values
    assert encode_command(msg) == expected
    assert decode_command(expected) == msg


def test_required_header_fields_are_written_even_when_zero():
    data = encode_command(CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, 0, 0)))
    assert data == b"\x0a\x08\x08\x81\x80\x0d\x10\x00\x18\x00"


def _monitoring(q, seq=3, state=SessionState.COMMANDING_ACTIVE, commanded=None, tp=0.5) -> MonitoringMessage:
    return MonitoringMessage(
        header=MessageHeader(MONITORING_MESSAGE_ID, seq, 0),
        robot_info=RobotInfo(7, SafetyState.NORMAL_OPERATION, (DriveState.ACTIVE,) * 7),
        monitor_data=MonitorData(measured_joint_position=q, measured_torque=q, commanded_joint_position=commanded,
                                 timestamp=(12, 345)),
        connection_info=ConnectionInfo(state, ConnectionQuality.GOOD, 5, 1),
        ipo_data=IpoData(joint_position=q, tracking_performance=tp))


@given(joints, u32, st.sampled_from(list(SessionState)), st.sampled_from(["1", "2.5", "2.7"]))
def test_monitoring_round_trip(q, seq, state, version):
    commanded = q if version == "1" else None
    msg = _monitoring(q, seq, state, commanded)
    assert decode_monitoring(encode_monitoring(msg, version), version) == msg


@given(joints, u32, u32, st.tuples(*[finite] * 6))
def test_command_round_trip(q, seq, reflected, wrench):
    msg = CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, seq, reflected),
                         CommandData(joint_position=q, wrench=wrench, joint_torque=q))
    assert decode_command(encode_command(msg)) == msg


def test_version_differences():
    q = tuple(float(i) for i in range(7))
    with pytest.raises(ValueError, match="commandedJointPosition"):
        encode_monitoring(_monitoring(q, commanded=q), "2.5")
    # a 1.x message read as 2.x: field 3 of the monitoring data is unknown there and skipped
    data = encode_monitoring(_monitoring(q, commanded=q), "1")
    assert decode_monitoring(data, "2.5").monitor_data.commanded_joint_position is None
    pose = CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, 0, 0),
                          CommandData(cartesian_pose=(0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0), cartesian_pose_name="tcp"))
    with pytest.raises(ValueError, match="Cartesian pose"):
        encode_command(pose, "1")
    assert decode_command(encode_command(pose, "2.5"), "2.5") == pose


def test_decoder_accepts_packed_joints_and_skips_unknown_fields():
    q = tuple(float(i) for i in range(7))
    packed_joints = wire.field_bytes(1, wire.field_packed_doubles(1, q))
    data = (wire.field_bytes(1, b"\x08\x81\x80\x0d\x10\x01\x18\x02") + wire.field_bytes(2, packed_joints)
            + wire.field_bytes(9, b"unknown") + wire.field_varint(14, 99))
    msg = decode_command(data)
    assert msg.command_data.joint_position == q
    assert msg.header == MessageHeader(COMMAND_MESSAGE_ID, 1, 2)


def test_decoder_refuses_bad_messages():
    q = tuple(float(i) for i in range(7))
    good = encode_monitoring(_monitoring(q))
    with pytest.raises(DecodeError):
        decode_monitoring(good[:-3])  # truncated inside the last double
    with pytest.raises(DecodeError, match="header"):
        decode_monitoring(wire.field_bytes(1, b"\x08\x01"))  # sequence counters missing
    with pytest.raises(DecodeError, match="joint values"):
        decode_monitoring(encode_monitoring(_monitoring(q), dof=7), dof=6)
    nan = (float("nan"), *q[1:])
    with pytest.raises(DecodeError, match="not finite"):
        decode_monitoring(encode_monitoring(_monitoring(nan)))
    bad_state = (wire.field_bytes(1, b"\x08\x01\x10\x01\x18\x00")
                 + wire.field_bytes(4, wire.field_varint(1, 9) + wire.field_varint(2, 0)))
    with pytest.raises(DecodeError, match="SessionState"):
        decode_monitoring(bad_state)


# -- 2.7 framing -----------------------------------------------------------------------------------------------

def test_frame_layout_and_crc():
    payload = b"\x0a\x02\x08\x01"
    framed = frame(payload)
    assert framed == struct.pack("<I", 4) + payload + struct.pack("<I", zlib.crc32(payload))
    assert unframe(framed) == payload
    assert pack_datagram(payload, "1") == payload and pack_datagram(payload, "2.7") == framed
    assert unpack_datagram(framed, "2.7") == payload


@given(st.binary(max_size=200), st.integers(0, 10**6))
def test_corrupted_frames_are_refused(payload, where):
    framed = bytearray(frame(payload))
    i = where % len(framed)
    framed[i] ^= 0xFF
    with pytest.raises(FramingError):
        unframe(bytes(framed))
    with pytest.raises(FramingError):
        unframe(frame(payload)[:-1])


def test_datagrams_over_1500_bytes_are_refused():
    with pytest.raises(ValueError):
        pack_datagram(b"\x00" * 1501, "1")
    with pytest.raises(FramingError):
        unpack_datagram(b"\x00" * 1501, "2.5")


# -- the reply process's fast paths ------------------------------------------------------------------------------

@given(u32, u32, st.one_of(st.none(), joints), st.sampled_from(["1", "2.5", "2.7"]))
def test_template_encoder_matches_the_reference_encoder_byte_for_byte(seq, reflected, q, version):
    from dpaftg_ctrl.drivers.fri.fastpath import CommandEncoder

    ref = CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, seq, reflected),
                         None if q is None else CommandData(joint_position=q))
    assert CommandEncoder(version, 7).encode(seq, reflected, q) == pack_datagram(encode_command(ref, version),
                                                                                 version)


def test_template_encoder_refuses_a_wrong_joint_count():
    from dpaftg_ctrl.drivers.fri.fastpath import CommandEncoder

    with pytest.raises(ValueError, match="7 joint values"):
        CommandEncoder("1", 7).encode(0, 0, (0.0,) * 6)


def test_decode_caches_never_return_a_stale_sub_message():
    q = tuple(float(i) for i in range(7))
    a = _monitoring(q, state=SessionState.COMMANDING_ACTIVE)
    b = MonitoringMessage(a.header, RobotInfo(7, SafetyState.SAFETY_STOP_LEVEL_1, (DriveState.OFF,) * 7),
                          a.monitor_data, ConnectionInfo(SessionState.MONITORING_WAIT, ConnectionQuality.POOR, 1, 2),
                          a.ipo_data)
    for msg in (a, b, a, a, b):
        assert decode_monitoring(encode_monitoring(msg)) == msg
    bad = encode_monitoring(b).replace(wire.field_varint(2, SafetyState.SAFETY_STOP_LEVEL_1),
                                       wire.field_varint(2, 9))  # no such safety state
    for _ in range(2):  # a refused sub-message is refused every time, never served from a cache
        with pytest.raises(DecodeError, match="SafetyState"):
            decode_monitoring(bad)


def test_values_no_controller_sends_are_refused():
    """Found by ``dpaftg fuzz fri``: a send period of 4e6 ms made one reply jump a joint to its limit."""
    q = tuple(float(i) * 0.5 for i in range(7))
    ok = _monitoring(q)
    assert decode_monitoring(encode_monitoring(ok)) == ok

    def refused(msg, why):
        with pytest.raises(DecodeError, match=why):
            decode_monitoring(encode_monitoring(msg))

    refused(dataclasses.replace(ok, connection_info=ConnectionInfo(SessionState.COMMANDING_ACTIVE,
                                                                   ConnectionQuality.GOOD, 101, 1)), "sendPeriod")
    refused(dataclasses.replace(ok, connection_info=ConnectionInfo(SessionState.COMMANDING_ACTIVE,
                                                                   ConnectionQuality.GOOD, 5, 101)),
            "receiveMultiplier")
    refused(_monitoring(q, tp=float("nan")), "trackingPerformance")
    refused(_monitoring((7.0, *q[1:])), "beyond")  # no LBR joint turns beyond 2 pi
    refused(dataclasses.replace(ok, monitor_data=MonitorData(measured_joint_position=q, measured_torque=(1e5,) * 7,
                                                             timestamp=(12, 345))), "beyond")
    refused(dataclasses.replace(ok, monitor_data=MonitorData(measured_joint_position=q, timestamp=(12, 10**9))),
            "nanosec")
    cmd = CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, 1, 2), CommandData(wrench=(float("inf"),) * 6))
    with pytest.raises(DecodeError, match="non-finite"):
        decode_command(encode_command(cmd))
