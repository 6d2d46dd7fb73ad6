"""CANSimple codec: ids, payload layouts against known frames, refusal of malformed frames."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dpaftg_ctrl.drivers.can_gripper.cansimple import (
    AxisState,
    CanDecodeError,
    ClearErrors,
    Cmd,
    ControlMode,
    EncoderEstimates,
    Estop,
    Heartbeat,
    InputMode,
    Iq,
    OdriveError,
    SetAxisState,
    SetControllerMode,
    SetInputPos,
    SetLimits,
    arbitration_id,
    decode,
    error_names,
    split_id,
)


def test_ids_are_node_shifted_by_five_or_command():
    assert arbitration_id(0, Cmd.HEARTBEAT) == 0x001
    assert arbitration_id(1, Cmd.SET_INPUT_VEL) == 0x02D
    assert arbitration_id(3, Cmd.SET_INPUT_POS) == 3 << 5 | 0x0C
    assert split_id(0x7FF) == (63, 31)
    with pytest.raises(ValueError):
        arbitration_id(64, 1)
    with pytest.raises(CanDecodeError):
        split_id(0x800)


def test_command_ids_match_the_protocol_table():
    assert [int(c) for c in (Cmd.HEARTBEAT, Cmd.ESTOP, Cmd.GET_ERROR, Cmd.SET_AXIS_STATE, Cmd.GET_ENCODER_ESTIMATES,
                             Cmd.SET_CONTROLLER_MODE, Cmd.SET_INPUT_POS, Cmd.SET_LIMITS, Cmd.GET_IQ,
                             Cmd.CLEAR_ERRORS)] == [0x01, 0x02, 0x03, 0x07, 0x09, 0x0B, 0x0C, 0x0F, 0x14, 0x18]


def test_known_frames_decode():
    # heartbeat of node 1: axis_error 0x80000001, state 8 (closed loop), procedure result 0, trajectory done
    node, hb = decode(0x021, bytes([0x01, 0x00, 0x00, 0x80, 0x08, 0x00, 0x01, 0x00]))
    assert node == 1 and hb == Heartbeat(0x80000001, AxisState.CLOSED_LOOP_CONTROL, 0, True)
    node, enc = decode(0x009, struct.pack("<ff", 1.5, -0.25))
    assert node == 0 and enc == EncoderEstimates(1.5, -0.25)


def test_payload_layouts():
    assert SetInputPos(1.0, 0.5, -0.25).frame(1) == (0x02C, struct.pack("<fhh", 1.0, 500, -250))
    assert SetAxisState(AxisState.CLOSED_LOOP_CONTROL).payload() == bytes([8, 0, 0, 0])
    assert SetControllerMode(ControlMode.POSITION_CONTROL, InputMode.TRAP_TRAJ).payload() == struct.pack("<II", 3, 5)
    assert SetLimits(20.0, 10.0).payload() == struct.pack("<ff", 20.0, 10.0)
    assert ClearErrors().payload() == b"\x00" and Estop().payload() == b""
    assert SetInputPos(0.0, 1e6, -1e6).payload()[4:] == struct.pack("<hh", 32767, -32768)  # saturates, no wrap


@given(st.floats(allow_nan=False, allow_infinity=False, width=32),
       st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_float_pairs_round_trip(a, b):
    for cls in (EncoderEstimates, Iq, SetLimits):
        arb, data = cls(a, b).frame(5)
        node, m = decode(arb, data)
        assert node == 5 and isinstance(m, cls) and dataclasses.astuple(m) == (a, b)


def test_malformed_frames_are_refused():
    with pytest.raises(CanDecodeError, match="needs 8 bytes"):
        decode(0x001, b"\x00" * 7)
    with pytest.raises(CanDecodeError, match="remote"):
        decode(0x009, b"", is_remote=True)
    with pytest.raises(CanDecodeError, match="not handled"):
        decode(arbitration_id(0, Cmd.GET_TEMPERATURE), b"\x00" * 8)
    with pytest.raises(CanDecodeError, match="extended"):
        decode(0x009, b"\x00" * 8, is_extended=True)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_are_refused_by_the_codec(bad):
    """Found by ``dpaftg fuzz can``: float32 fields decoded NaN and inf (a limit, a position, a current)."""
    for cls in (EncoderEstimates, Iq, SetLimits):
        arb, data = cls(bad, 1.0).frame(5)
        with pytest.raises(CanDecodeError, match=r"nan|inf"):
            decode(arb, data)
    with pytest.raises(CanDecodeError, match="input_pos"):
        decode(*SetInputPos(bad).frame(5))


@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
def test_decode_raises_only_decode_errors(arb, data, remote):
    try:
        node, m = decode(arb, data, is_remote=remote)
    except CanDecodeError:
        return
    assert node == arb >> 5 and not remote
    assert all(math.isfinite(v) for v in dataclasses.astuple(m) if isinstance(v, float))


def test_error_names():
    assert error_names(int(OdriveError.ESTOP_REQUESTED | OdriveError.DRV_FAULT)) == ["DRV_FAULT", "ESTOP_REQUESTED"]
    assert error_names(1 << 20) == ["bit20"]
