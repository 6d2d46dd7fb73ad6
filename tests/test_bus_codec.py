"""Bus messages: exact round trips, and every malformed record refused with DecodeError (fuzzed)."""

from __future__ import annotations

import contextlib
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dpaftg_ctrl.bus.codec import (
    HEADER,
    DecodeError,
    EStopMsg,
    EventMsg,
    GripperMsg,
    JointStateMsg,
    Kind,
    PlanMsg,
    SequenceCheck,
    StatusMsg,
    TaskMsg,
    VectorMsg,
    WrenchMsg,
    decode,
)
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.types import SafetyEvent, SafetyEventKind, Severity

EXAMPLES = [
    JointStateMsg(1, 0.5, np.arange(7.0), -np.arange(7.0)),
    WrenchMsg(2, 0.6, np.array([1.0, 2, 3, 0.1, 0.2, 0.3])),
    VectorMsg(3, 0.7, np.linspace(-1, 1, 7), flags=1),
    PlanMsg(4, 0.8, np.arange(12.0).reshape(3, 4), skill=5),
    PlanMsg(5, 0.9, np.zeros(0), skill=-1),
    EventMsg(6, SafetyEvent(1.0, SafetyEventKind.FORCE_ABORT, Severity.STOP, "chisel_ft", "|F| 70 N > 60 N")),
    EStopMsg(7, 1.1, True, "operator pressed the button"),
    GripperMsg(8, 1.2, 0.04, -0.01, 12.0, True),
    StatusMsg(9, 1.3, 42, 3, 17, 5, 0.12, 3.5e-4),
    TaskMsg(10, 1.4, {"shape": "square", "polygon": [[0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1]], "grasped": False}),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg) -> None:
    out = decode(msg.encode())
    assert type(out) is type(msg)
    for name in msg.__slots__:
        if name == "sent_ns":
            assert out.sent_ns > 0
            continue
        a, b = getattr(msg, name), getattr(out, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
            assert a.shape == b.shape
        else:
            assert a == b, name


def test_sizes_are_compact() -> None:
    assert HEADER.size == 32
    assert len(JointStateMsg(0, 0.0, np.zeros(7), np.zeros(7)).encode()) == 32 + 2 + 112
    assert len(WrenchMsg(0, 0.0, np.zeros(6)).encode()) == 32 + 48


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_truncated_and_extended_records_are_refused(msg) -> None:
    raw = msg.encode()
    for cut in (0, 5, HEADER.size - 1, HEADER.size, len(raw) - 1):
        with pytest.raises(DecodeError):
            decode(raw[:cut])
    with pytest.raises(DecodeError):
        decode(raw + b"\x00")


def test_bad_header_fields() -> None:
    raw = bytearray(WrenchMsg(1, 0.0, np.zeros(6)).encode())
    with pytest.raises(DecodeError, match="magic"):
        decode(b"XXXX" + bytes(raw[4:]))
    bad = raw.copy()
    bad[4] = 9
    with pytest.raises(DecodeError, match="version"):
        decode(bytes(bad))
    bad = raw.copy()
    bad[5] = 200
    with pytest.raises(DecodeError, match="kind"):
        decode(bytes(bad))
    bad = raw.copy()
    struct.pack_into("<d", bad, 16, float("nan"))
    with pytest.raises(DecodeError, match="stamp"):
        decode(bytes(bad))
    with pytest.raises(DecodeError, match="expected a PLAN"):
        PlanMsg.decode(bytes(raw))


def test_non_finite_values_are_refused() -> None:
    raw = bytearray(JointStateMsg(1, 0.0, np.zeros(7), np.zeros(7)).encode())
    struct.pack_into("<d", raw, HEADER.size + 2 + 8 * 3, float("inf"))
    with pytest.raises(DecodeError, match="NaN or inf"):
        decode(bytes(raw))
    raw = bytearray(PlanMsg(1, 0.0, np.ones(4)).encode())
    struct.pack_into("<d", raw, len(raw) - 8, float("nan"))
    with pytest.raises(DecodeError, match="NaN or inf"):
        decode(bytes(raw))
    with pytest.raises(ValueError, match="NaN"):
        PlanMsg(1, 0.0, np.array([np.nan])).encode()


def test_plan_shape_fields_are_checked() -> None:
    raw = bytearray(PlanMsg(1, 0.0, np.ones((2, 3))).encode())
    struct.pack_into("<I", raw, HEADER.size + 16 + 4 * 2, 7)  # a size beyond ndim
    with pytest.raises(DecodeError, match="beyond its dimensions"):
        decode(bytes(raw))
    raw = bytearray(PlanMsg(1, 0.0, np.ones((2, 3))).encode())
    struct.pack_into("<I", raw, HEADER.size + 16, 1 << 20)
    with pytest.raises(DecodeError):
        decode(bytes(raw))


@given(st.binary(max_size=400))
def test_fuzz_random_bytes_never_crash(data: bytes) -> None:
    with contextlib.suppress(DecodeError):
        decode(data)


@given(st.sampled_from(EXAMPLES), st.data())
def test_fuzz_mutated_messages_decode_or_refuse(msg, data) -> None:
    raw = bytearray(msg.encode())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    try:
        out = decode(bytes(raw))
    except DecodeError:
        return
    for name in getattr(out, "__slots__", ()):  # whatever decodes is well-formed and finite
        val = getattr(out, name)
        if isinstance(val, np.ndarray):
            assert np.all(np.isfinite(val))
        elif isinstance(val, float):
            assert np.isfinite(val)


def test_sequence_check() -> None:
    seq = SequenceCheck()
    assert seq.accept("plan", 10) and seq.accept("plan", 11)
    assert not seq.accept("plan", 11) and not seq.accept("plan", 3)
    assert seq.accept("plan", 15) and seq.gaps == 3 and seq.refused == 2
    assert seq.accept("other", 1)


def test_key_scheme() -> None:
    keys = Keys("dpaftg", "sim_pair")
    assert keys.joints("chisel_arm") == "dpaftg/sim_pair/joints/chisel_arm"
    assert keys.plan == "dpaftg/sim_pair/plan" and keys.estop == "dpaftg/sim_pair/estop"
    assert keys.topic("dpaftg/sim_pair/wrench/chisel_ft") == ("wrench", "chisel_ft")
    with pytest.raises(ValueError):
        Keys("dpaftg", "bad/cell")
    with pytest.raises(ValueError):
        keys.joints("a*b")
    assert Kind.PLAN == 4


def test_task_context_must_be_a_bounded_json_object_of_finite_numbers() -> None:
    good = TaskMsg(1, 0.5, {"center": [0.0, 0.6], "flaps": [{"lifted": True}]}).encode()
    assert TaskMsg.decode(good).context["flaps"][0]["lifted"] is True
    with pytest.raises(ValueError, match="cannot go on the bus"):
        TaskMsg(2, 0.5, {"yaw": float("nan")}).encode()
    with pytest.raises(ValueError, match="exceeds"):
        TaskMsg(3, 0.5, {"blob": "x" * (1 << 17)}).encode()
    header = good[:HEADER.size]
    for body, why in ((b'{"yaw": NaN}', "NaN"), (b"[1, 2]", "not an object"), (b'{"a": ', "not JSON"),
                      (b"\xff\xfe", "UTF-8")):
        with pytest.raises(DecodeError, match=why):
            TaskMsg.decode(header + body)


@pytest.mark.parametrize(("body", "why"), [
    (b'{"yaw": 1e999}', "not finite"), (b'{"yaw": -1e999}', "not finite"),
    (b'{"n": ' + b"9" * 5000 + b"}", "digits"), (b'{"n": ' + b"1" * 21 + b"}", "digits"),
    (b'{"d":' + b"[" * 30000 + b"]" * 30000 + b"}", "nested"), (b'{"d":' + b"[" * 40 + b"]" * 40 + b"}", "nested"),
])
def test_task_contexts_found_by_the_fuzzer_are_refused_with_decode_error(body, why) -> None:
    """``dpaftg fuzz bus`` found these escaping as RecursionError or ValueError, or accepted as inf."""
    header = TaskMsg(1, 0.5, {}).encode()[:HEADER.size]
    with pytest.raises(DecodeError, match=why):
        TaskMsg.decode(header + body)
    deep: dict = {}
    for _ in range(40):
        deep = {"k": deep}
    for context in (deep, {"n": 10 ** 25}):  # the sender refuses what the receiver would
        with pytest.raises(ValueError, match="cannot go on the bus"):
            TaskMsg(2, 0.5, context).encode()
    assert TaskMsg.decode(header + b'{"d":' + b"[" * 30 + b"]" * 30 + b', "n": -12345678901234567890}').context


def test_plan_shapes_found_by_the_fuzzer_are_refused() -> None:
    raw = bytearray(PlanMsg(1, 0.0, np.ones(1)).encode())
    struct.pack_into("<B", raw, HEADER.size + 12, 0)  # ndim 0: decoded as a scalar, re-encoded as shape (1,)
    with pytest.raises(DecodeError, match="dimensions"):
        decode(bytes(raw))
    raw = bytearray(PlanMsg(1, 0.0, np.zeros((0, 1))).encode())
    struct.pack_into("<I", raw, HEADER.size + 20, 2**32 - 1)  # (0, 2**32-1): no value, yet no array holds it
    with pytest.raises(DecodeError, match="size beyond"):
        decode(bytes(raw))


def test_plans_carry_their_epoch() -> None:
    msg = PlanMsg(7, 0.5, np.ones(3), skill=2, epoch=2**64 - 1)
    assert decode(msg.encode()).epoch == 2**64 - 1
    with pytest.raises(ValueError, match="epoch"):
        PlanMsg(7, 0.5, np.ones(3), epoch=2**64).encode()
