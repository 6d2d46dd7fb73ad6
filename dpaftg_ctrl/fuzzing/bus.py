"""Fuzz target ``bus``: every message kind of :mod:`dpaftg_ctrl.bus.codec` (documented refusal: ``DecodeError``).

Valid messages of every kind are drawn with random contents (empty and longest texts, plans of 0 to 4
dimensions, task contexts), then broken (:mod:`~dpaftg_ctrl.fuzzing.mutate`); "structured" cases are valid
headers in front of bodies a careless or hostile peer would send: task contexts with ``1e999``, deep nesting,
thousand-digit integers, ``NaN``; plans with extreme shapes; texts with wrong lengths. What ``decode`` accepts
must hold finite numbers only, re-encode without error, and decode again to the same message.
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import numpy as np

from dpaftg_ctrl.bus.codec import (
    HEADER,
    MAGIC,
    MAX_DOF,
    MAX_TEXT,
    VERSION,
    DecodeError,
    EStopMsg,
    EventMsg,
    GripperMsg,
    JointStateMsg,
    Kind,
    PlanMsg,
    StatusMsg,
    TaskMsg,
    VectorMsg,
    WrenchMsg,
    decode,
)
from dpaftg_ctrl.fuzzing.mutate import Mutator
from dpaftg_ctrl.fuzzing.target import Case, FuzzCheckError, FuzzTarget
from dpaftg_ctrl.types import SafetyEvent, SafetyEventKind, Severity

__all__ = ["BusCodecTarget"]

_TEXTS = ("", "x", "chisel_ft", "ü" * 5, "a" * MAX_TEXT, "é" * (MAX_TEXT // 2))


def _floats(mut: Mutator, n: int) -> np.ndarray:
    scale = mut.choice((1.0, 1e-300, 1e6, 1e300))
    return mut.normal(n, scale)


def valid_message(mut: Mutator) -> Any:
    """A random valid message of a random kind."""
    seq = mut.choice((0, 1, mut.integer(0, 1 << 40), (1 << 64) - 1))
    stamp = mut.choice((0.0, mut.rng.random() * 1e4, -1.0, 1e300))
    k = mut.integer(0, 9)
    if k == 0:
        n = mut.choice((1, 7, MAX_DOF))
        return JointStateMsg(seq, stamp, _floats(mut, n), _floats(mut, n))
    if k == 1:
        return WrenchMsg(seq, stamp, _floats(mut, 6))
    if k == 2:
        return VectorMsg(seq, stamp, _floats(mut, mut.choice((1, 7, 14, MAX_DOF))), flags=mut.integer(0, 0xFFFF))
    if k in (3, 4):
        ndim = mut.integer(0, 4)
        shape = tuple(mut.choice((0, 1, 2, 3, 8)) for _ in range(ndim))
        epoch = mut.choice((0, 1, mut.integer(0, 1 << 62), (1 << 64) - 1))
        return PlanMsg(seq, stamp, _floats(mut, math.prod(shape)).reshape(shape), mut.integer(-1, 64),
                       epoch=epoch)
    if k == 5:
        event = SafetyEvent(stamp, mut.choice(list(SafetyEventKind)), mut.choice(list(Severity)),
                            mut.choice(_TEXTS), mut.choice(_TEXTS))
        return EventMsg(seq, event)
    if k == 6:
        return EStopMsg(seq, stamp, mut.chance(0.5), mut.choice(_TEXTS))
    if k == 7:
        width, vel, force = (float(v) for v in _floats(mut, 3))
        return GripperMsg(seq, stamp, width, vel, force, mut.chance(0.5))
    if k == 8:
        return StatusMsg(seq, stamp, mut.integer(0, 1 << 40), mut.integer(-1, 100), mut.integer(0, 1 << 31),
                         mut.integer(0, 7), mut.rng.random(), mut.rng.random())
    ctx = {"shape": mut.choice(("square", "circle")), "polygon": _floats(mut, 6).reshape(3, 2).tolist(),
           "grasped": mut.chance(0.5), "n": mut.integer(-(1 << 62), 1 << 62)}
    return TaskMsg(seq, stamp, ctx)


def encoded(msg: Any, mut: Mutator) -> bytes:
    """``msg.encode()`` with a drawn ``sent_ns`` (the encoder stamps the clock: cases must replay)."""
    raw = bytearray(msg.encode())
    struct.pack_into("<Q", raw, 24, mut.integer(0, (1 << 64) - 1))
    return bytes(raw)


def _header(kind: Kind, seq: int = 1, stamp: float = 0.5) -> bytes:
    return HEADER.pack(MAGIC, VERSION, int(kind), 0, seq, stamp, 0)


_TASK_BODIES = (
    b'{"yaw": 1e999}', b'{"yaw": -1e999}', b'{"yaw": NaN}', b'{"yaw": Infinity}', b'{"yaw": -Infinity}',
    b'{"n": ' + b"9" * 5000 + b"}", b'{"n": -' + b"1" * 400 + b"}", b'{"x": 1e308, "y": -1e308}',
    b'{"a": 1, "a": 2}', b'{"s": "\\ud800"}', b'{"z": 0.' + b"0" * 2000 + b"1}", b"[]", b"null", b'"text"',
    b"{" + b'"k":{' * 40 + b"}" * 41)


def structured_case(mut: Mutator) -> bytes:
    """A valid header in front of a body chosen to hit the limits of one decoder."""
    k = mut.integer(0, 5)
    if k == 0:  # task contexts: non-finite and huge numbers, deep nesting, not an object
        if mut.chance(0.5):
            body = mut.choice(_TASK_BODIES)
        else:
            depth = mut.choice((33, 100, 1000, 30000))
            body = b'{"d":' + b"[" * depth + b"]" * depth + b"}"
        return _header(Kind.TASK) + body
    if k == 1:  # plans: extreme shapes against the body actually sent
        ndim = mut.integer(0, 6)
        dims = [mut.choice((0, 1, 7, 1 << 16, (1 << 32) - 1)) for _ in range(4)]
        values = mut.normal(mut.integer(0, 16)).astype("<f8").tobytes()
        epoch = mut.choice((0, (1 << 64) - 1))
        return _header(Kind.PLAN) + struct.pack("<QiB3x4I", epoch, mut.integer(-5, 5), ndim, *dims) + values
    if k == 2:  # text lengths that disagree with the text
        n_src, n_msg = mut.choice((0, 5, MAX_TEXT, MAX_TEXT + 1, 0xFFFF)), mut.choice((0, 3, 0xFFFF))
        text = mut.bytes(mut.integer(0, 40))
        return (_header(Kind.EVENT) + struct.pack("<BBHH", mut.integer(0, 3), mut.integer(0, 40), n_src, n_msg)
                + text)
    if k == 3:  # vectors and joint states with counts that do not match their bodies
        n = mut.choice((0, 1, 7, MAX_DOF, MAX_DOF + 1, 0xFFFF))
        kind = mut.choice((Kind.COMMAND, Kind.JOINT_STATE))
        values = np.full(mut.integer(0, 20), mut.extreme_float()).astype("<f8").tobytes()
        return _header(kind) + struct.pack("<H", n) + values
    if k == 4:  # a valid body under a non-finite or extreme stamp
        raw = bytearray(encoded(valid_message(mut), mut))
        struct.pack_into("<d", raw, 16, mut.extreme_float())
        return bytes(raw)
    # e-stops and grippers with flags beyond 0/1 and non-finite numbers
    if mut.chance(0.5):
        return _header(Kind.ESTOP) + struct.pack("<BH", mut.integer(0, 255), mut.integer(0, 20)) + b"stop"
    return _header(Kind.GRIPPER) + struct.pack("<dddB", mut.extreme_float(), 0.0, mut.extreme_float(),
                                                mut.integer(0, 255))


def _finite(value: Any) -> bool:
    if isinstance(value, np.ndarray):
        return bool(np.all(np.isfinite(value)))
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    if isinstance(value, SafetyEvent):
        return math.isfinite(value.stamp)
    return True


def _same(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    for name in a.__slots__:
        if name == "sent_ns":
            continue
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if x.shape != y.shape or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


class BusCodecTarget(FuzzTarget):
    name = "bus"
    documented = (DecodeError,)
    description = "bus messages (dpaftg_ctrl.bus.codec.decode)"

    def generate(self, mut: Mutator) -> Case:
        if mut.chance(0.15):
            return Case("structured", structured_case(mut))
        valid = encoded(valid_message(mut), mut)
        kind, data = mut.mutate(valid, encoded(valid_message(mut), mut), max_random=512)
        if kind != "random" and mut.chance(0.02):
            data = bytes(data) + mut.bytes(mut.integer(60_000, 70_000))  # around MAX_TASK_BYTES
        return Case(kind, data)

    def run(self, case: Case) -> None:
        msg = decode(case.data)
        for name in msg.__slots__:
            if not _finite(getattr(msg, name)):
                raise FuzzCheckError(f"{type(msg).__name__}.{name} accepted a non-finite value")
        try:
            again = decode(msg.encode())
        except (ValueError, DecodeError) as exc:
            raise FuzzCheckError(f"{type(msg).__name__} decoded but cannot be sent again: {exc}") from None
        if not _same(msg, again):
            raise FuzzCheckError(f"{type(msg).__name__} changes when encoded and decoded again")
        if isinstance(msg, TaskMsg):
            json.dumps(msg.context, allow_nan=False)  # what a planner would do with it
