"""Compact binary messages of the bus: fixed-layout little-endian records behind a common header.

Header (32 bytes): magic ``b"DPFT"``, version u8, kind u8, flags u16, sequence u64, stamp f64 (the cell clock
time of the content, s), sent_ns u64 (host monotonic ns at publish: hand-over latency on one machine).

Every ``decode`` validates the whole record (length, magic, version, kind, counts within bounds, finite
values, UTF-8 text) and raises :class:`DecodeError` with the reason; a value from the bus is never used
unchecked. :class:`SequenceCheck` refuses repeated or older sequence numbers per stream.
"""

from __future__ import annotations

import enum
import json
import math
import struct
import time
from dataclasses import dataclass, field

import numpy as np

from dpaftg_ctrl.types import SafetyEvent, SafetyEventKind, Severity

__all__ = [
    "HEADER",
    "MAGIC",
    "VERSION",
    "DecodeError",
    "EStopMsg",
    "EventMsg",
    "GripperMsg",
    "Header",
    "JointStateMsg",
    "Kind",
    "PlanMsg",
    "SequenceCheck",
    "StatusMsg",
    "TaskMsg",
    "VectorMsg",
    "WrenchMsg",
    "decode",
    "peek_header",
]

MAGIC = b"DPFT"
VERSION = 1
HEADER = struct.Struct("<4sBBHQdQ")
MAX_DOF = 64
MAX_PLAN_VALUES = 1 << 16
MAX_TEXT = 1024
MAX_TASK_BYTES = 1 << 16


class Kind(enum.IntEnum):
    JOINT_STATE = 1
    WRENCH = 2
    COMMAND = 3
    PLAN = 4
    EVENT = 5
    ESTOP = 6
    GRIPPER = 7
    STATUS = 8
    TASK = 9


class DecodeError(ValueError):
    """A message from the bus was refused; the text says why."""


@dataclass(frozen=True, slots=True)
class Header:
    kind: Kind
    seq: int
    stamp: float
    sent_ns: int
    flags: int = 0


def _header(kind: Kind, seq: int, stamp: float, flags: int = 0, sent_ns: int | None = None) -> bytes:
    if not math.isfinite(stamp):
        raise ValueError(f"message stamp must be finite, got {stamp}")
    return HEADER.pack(MAGIC, VERSION, int(kind), flags, seq, stamp,
                       time.monotonic_ns() if sent_ns is None else sent_ns)


def peek_header(buf: bytes | memoryview, kind: Kind | None = None) -> Header:
    if len(buf) < HEADER.size:
        raise DecodeError(f"message of {len(buf)} bytes is shorter than the {HEADER.size}-byte header")
    magic, version, k, flags, seq, stamp, sent_ns = HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise DecodeError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise DecodeError(f"unsupported message version {version} (this node speaks {VERSION})")
    try:
        k = Kind(k)
    except ValueError:
        raise DecodeError(f"unknown message kind {k}") from None
    if kind is not None and k is not kind:
        raise DecodeError(f"expected a {kind.name} message, got {k.name}")
    if not math.isfinite(stamp):
        raise DecodeError(f"stamp {stamp} is not finite")
    return Header(k, seq, stamp, sent_ns, flags)


def _floats(buf: bytes | memoryview, offset: int, n: int, what: str) -> np.ndarray:
    arr = np.frombuffer(buf, dtype="<f8", count=n, offset=offset).astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise DecodeError(f"{what} contains NaN or inf")
    return arr


def _expect_len(buf: bytes | memoryview, n: int, what: str) -> None:
    if len(buf) != n:
        raise DecodeError(f"{what}: expected {n} bytes, got {len(buf)}")


def _text(raw: bytes, what: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DecodeError(f"{what} is not UTF-8: {exc}") from None


def _clip_text(text: str) -> bytes:
    raw = text.encode("utf-8")[:MAX_TEXT]
    return raw.decode("utf-8", "ignore").encode("utf-8")


_U16 = struct.Struct("<H")


@dataclass(frozen=True, slots=True)
class VectorMsg:
    """A vector of one device: a filtered command (``COMMAND``)."""

    seq: int
    stamp: float
    values: np.ndarray
    kind: Kind = Kind.COMMAND
    flags: int = 0
    sent_ns: int = 0

    def encode(self) -> bytes:
        v = np.ascontiguousarray(self.values, dtype="<f8")
        if v.ndim != 1 or not 0 < v.shape[0] <= MAX_DOF:
            raise ValueError(f"vector of shape {v.shape}: expected 1..{MAX_DOF} values")
        return _header(self.kind, self.seq, self.stamp, self.flags) + _U16.pack(v.shape[0]) + v.tobytes()

    @classmethod
    def decode(cls, buf: bytes | memoryview, kind: Kind = Kind.COMMAND) -> VectorMsg:
        h = peek_header(buf, kind)
        if len(buf) < HEADER.size + 2:
            raise DecodeError("vector message without a length")
        (n,) = _U16.unpack_from(buf, HEADER.size)
        if not 0 < n <= MAX_DOF:
            raise DecodeError(f"vector length {n} outside 1..{MAX_DOF}")
        _expect_len(buf, HEADER.size + 2 + 8 * n, f"{kind.name} of {n} values")
        return cls(h.seq, h.stamp, _floats(buf, HEADER.size + 2, n, kind.name), kind, h.flags, h.sent_ns)


@dataclass(frozen=True, slots=True)
class JointStateMsg:
    seq: int
    stamp: float
    q: np.ndarray
    qd: np.ndarray
    sent_ns: int = 0

    def encode(self) -> bytes:
        q = np.ascontiguousarray(self.q, dtype="<f8")
        qd = np.ascontiguousarray(self.qd, dtype="<f8")
        if q.ndim != 1 or q.shape != qd.shape or not 0 < q.shape[0] <= MAX_DOF:
            raise ValueError(f"joint state of shapes {q.shape}, {qd.shape}")
        return _header(Kind.JOINT_STATE, self.seq, self.stamp) + _U16.pack(q.shape[0]) + q.tobytes() + qd.tobytes()

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> JointStateMsg:
        h = peek_header(buf, Kind.JOINT_STATE)
        if len(buf) < HEADER.size + 2:
            raise DecodeError("joint state without a dof count")
        (n,) = _U16.unpack_from(buf, HEADER.size)
        if not 0 < n <= MAX_DOF:
            raise DecodeError(f"dof {n} outside 1..{MAX_DOF}")
        _expect_len(buf, HEADER.size + 2 + 16 * n, f"joint state of {n} joints")
        off = HEADER.size + 2
        return cls(h.seq, h.stamp, _floats(buf, off, n, "q"), _floats(buf, off + 8 * n, n, "qd"), h.sent_ns)


_WRENCH = struct.Struct("<6d")


@dataclass(frozen=True, slots=True)
class WrenchMsg:
    seq: int
    stamp: float
    wrench: np.ndarray  # [fx, fy, fz, tx, ty, tz]
    sent_ns: int = 0

    def encode(self) -> bytes:
        w = np.ascontiguousarray(self.wrench, dtype="<f8")
        if w.shape != (6,):
            raise ValueError(f"wrench of shape {w.shape}, expected (6,)")
        return _header(Kind.WRENCH, self.seq, self.stamp) + w.tobytes()

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> WrenchMsg:
        h = peek_header(buf, Kind.WRENCH)
        _expect_len(buf, HEADER.size + _WRENCH.size, "wrench")
        return cls(h.seq, h.stamp, _floats(buf, HEADER.size, 6, "wrench"), h.sent_ns)


_GRIPPER = struct.Struct("<dddB")


@dataclass(frozen=True, slots=True)
class GripperMsg:
    seq: int
    stamp: float
    width: float
    velocity: float
    force: float
    grasped: bool
    sent_ns: int = 0

    def encode(self) -> bytes:
        vals = (self.width, self.velocity, self.force)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"gripper state not finite: {vals}")
        return _header(Kind.GRIPPER, self.seq, self.stamp) + _GRIPPER.pack(*vals, int(bool(self.grasped)))

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> GripperMsg:
        h = peek_header(buf, Kind.GRIPPER)
        _expect_len(buf, HEADER.size + _GRIPPER.size, "gripper state")
        width, vel, force, grasped = _GRIPPER.unpack_from(buf, HEADER.size)
        if not all(math.isfinite(v) for v in (width, vel, force)):
            raise DecodeError("gripper state contains NaN or inf")
        if grasped > 1:
            raise DecodeError(f"gripper grasped flag {grasped} is not 0 or 1")
        return cls(h.seq, h.stamp, width, vel, force, bool(grasped), h.sent_ns)


_PLAN = struct.Struct("<iB3x4I")


@dataclass(frozen=True, slots=True)
class PlanMsg:
    """A plan: ``stamp`` = its observation time on the control node's clock, payload up to 4-D, skill index."""

    seq: int
    stamp: float
    payload: np.ndarray
    skill: int = -1
    sent_ns: int = 0

    def encode(self) -> bytes:
        p = np.ascontiguousarray(self.payload, dtype="<f8")
        if p.ndim > 4:
            raise ValueError(f"plan payload of {p.ndim} dimensions (at most 4)")
        if p.size > MAX_PLAN_VALUES:
            raise ValueError(f"plan payload of {p.size} values (at most {MAX_PLAN_VALUES})")
        if not np.all(np.isfinite(p)):
            raise ValueError("plan payload contains NaN or inf")
        shape = (*p.shape, *([0] * (4 - p.ndim)))
        return _header(Kind.PLAN, self.seq, self.stamp) + _PLAN.pack(int(self.skill), p.ndim, *shape) + p.tobytes()

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> PlanMsg:
        h = peek_header(buf, Kind.PLAN)
        if len(buf) < HEADER.size + _PLAN.size:
            raise DecodeError("plan message shorter than its layout")
        skill, ndim, *dims = _PLAN.unpack_from(buf, HEADER.size)
        if ndim > 4:
            raise DecodeError(f"plan payload of {ndim} dimensions (at most 4)")
        if any(d != 0 for d in dims[ndim:]):
            raise DecodeError("plan shape has sizes beyond its dimensions")
        shape = tuple(dims[:ndim])
        n = math.prod(shape)
        if n > MAX_PLAN_VALUES:
            raise DecodeError(f"plan payload of {n} values (at most {MAX_PLAN_VALUES})")
        _expect_len(buf, HEADER.size + _PLAN.size + 8 * n, f"plan of shape {shape}")
        payload = _floats(buf, HEADER.size + _PLAN.size, n, "plan payload").reshape(shape)
        return cls(h.seq, h.stamp, payload, skill, h.sent_ns)


_KINDS = list(SafetyEventKind)
_EVENT = struct.Struct("<BBHH")


@dataclass(frozen=True, slots=True)
class EventMsg:
    seq: int
    event: SafetyEvent
    sent_ns: int = 0

    def encode(self) -> bytes:
        e = self.event
        source, message = _clip_text(e.source), _clip_text(e.message)
        body = _EVENT.pack(int(e.severity), _KINDS.index(e.kind), len(source), len(message))
        return _header(Kind.EVENT, self.seq, e.stamp) + body + source + message

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> EventMsg:
        h = peek_header(buf, Kind.EVENT)
        if len(buf) < HEADER.size + _EVENT.size:
            raise DecodeError("event message shorter than its layout")
        sev, kind, n_src, n_msg = _EVENT.unpack_from(buf, HEADER.size)
        try:
            severity = Severity(sev)
        except ValueError:
            raise DecodeError(f"unknown severity {sev}") from None
        if kind >= len(_KINDS):
            raise DecodeError(f"unknown event kind {kind}")
        if n_src > MAX_TEXT or n_msg > MAX_TEXT:
            raise DecodeError("event text too long")
        off = HEADER.size + _EVENT.size
        _expect_len(buf, off + n_src + n_msg, "event")
        raw = bytes(buf)
        source = _text(raw[off:off + n_src], "event source")
        message = _text(raw[off + n_src:off + n_src + n_msg], "event message")
        return cls(h.seq, SafetyEvent(h.stamp, _KINDS[kind], severity, source, message), h.sent_ns)


_ESTOP = struct.Struct("<BH")


@dataclass(frozen=True, slots=True)
class EStopMsg:
    """``engaged`` stops the cell within one tick; the reason is shown and logged."""

    seq: int
    stamp: float
    engaged: bool = True
    reason: str = ""
    sent_ns: int = 0

    def encode(self) -> bytes:
        reason = _clip_text(self.reason)
        return _header(Kind.ESTOP, self.seq, self.stamp) + _ESTOP.pack(int(bool(self.engaged)), len(reason)) + reason

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> EStopMsg:
        h = peek_header(buf, Kind.ESTOP)
        if len(buf) < HEADER.size + _ESTOP.size:
            raise DecodeError("e-stop message shorter than its layout")
        engaged, n = _ESTOP.unpack_from(buf, HEADER.size)
        if engaged > 1:
            raise DecodeError(f"e-stop flag {engaged} is not 0 or 1")
        if n > MAX_TEXT:
            raise DecodeError("e-stop reason too long")
        off = HEADER.size + _ESTOP.size
        _expect_len(buf, off + n, "e-stop")
        return cls(h.seq, h.stamp, bool(engaged), _text(bytes(buf)[off:off + n], "e-stop reason"), h.sent_ns)


_STATUS = struct.Struct("<QiIBdd")
STATUS_STOPPED = 1
STATUS_FILTER_ACTIVE = 2
STATUS_HOLDING = 4


@dataclass(frozen=True, slots=True)
class StatusMsg:
    """The control loop's summary each tick: tick index, active skill, plan version and age, last tick cost."""

    seq: int
    stamp: float
    tick: int
    skill: int
    plan_version: int
    flags: int
    plan_age: float
    tick_cost: float
    sent_ns: int = 0

    def encode(self) -> bytes:
        age = self.plan_age if math.isfinite(self.plan_age) else -1.0
        return _header(Kind.STATUS, self.seq, self.stamp) + _STATUS.pack(
            self.tick, self.skill, self.plan_version, self.flags, age, self.tick_cost)

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> StatusMsg:
        h = peek_header(buf, Kind.STATUS)
        _expect_len(buf, HEADER.size + _STATUS.size, "status")
        tick, skill, version, flags, age, cost = _STATUS.unpack_from(buf, HEADER.size)
        if not (math.isfinite(age) and math.isfinite(cost)):
            raise DecodeError("status contains NaN or inf")
        return cls(h.seq, h.stamp, tick, skill, version, flags, age, cost, h.sent_ns)


def _refuse_constant(name: str) -> float:
    raise DecodeError(f"task context contains {name}")


@dataclass(frozen=True, slots=True)
class TaskMsg:
    """What the task looks like to a human demonstrator (a simulated cell's ``task_context``: workpiece
    polygon, pose, lifted edges), for a planner in another process. A JSON object of finite numbers,
    strings, booleans, lists and objects, at most ``MAX_TASK_BYTES``."""

    seq: int
    stamp: float
    context: dict
    sent_ns: int = 0

    def encode(self) -> bytes:
        try:
            body = json.dumps(self.context, separators=(",", ":"), allow_nan=False).encode("utf-8")
        except (TypeError, ValueError) as exc:
            raise ValueError(f"task context cannot go on the bus: {exc}") from None
        if len(body) > MAX_TASK_BYTES:
            raise ValueError(f"task context of {len(body)} bytes exceeds {MAX_TASK_BYTES}")
        return _header(Kind.TASK, self.seq, self.stamp) + body

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> TaskMsg:
        h = peek_header(buf, Kind.TASK)
        n = len(buf) - HEADER.size
        if n > MAX_TASK_BYTES:
            raise DecodeError(f"task context of {n} bytes exceeds {MAX_TASK_BYTES}")
        text = _text(bytes(buf)[HEADER.size:], "task context")
        try:
            context = json.loads(text, parse_constant=_refuse_constant)
        except json.JSONDecodeError as exc:
            raise DecodeError(f"task context is not JSON: {exc}") from None
        if not isinstance(context, dict):
            raise DecodeError(f"task context is a JSON {type(context).__name__}, not an object")
        return cls(h.seq, h.stamp, context, h.sent_ns)


_DECODERS = {
    Kind.JOINT_STATE: JointStateMsg.decode, Kind.WRENCH: WrenchMsg.decode,
    Kind.COMMAND: lambda b: VectorMsg.decode(b, Kind.COMMAND), Kind.PLAN: PlanMsg.decode,
    Kind.EVENT: EventMsg.decode, Kind.ESTOP: EStopMsg.decode, Kind.GRIPPER: GripperMsg.decode,
    Kind.STATUS: StatusMsg.decode, Kind.TASK: TaskMsg.decode,
}


def decode(buf: bytes | memoryview) -> object:
    """Decode any message by the kind in its header."""
    return _DECODERS[peek_header(buf).kind](buf)


@dataclass
class SequenceCheck:
    """Per-stream sequence numbers: a repeated or older one is refused, a gap is counted."""

    last: dict[str, int] = field(default_factory=dict)
    gaps: int = 0
    refused: int = 0

    def accept(self, stream: str, seq: int) -> bool:
        prev = self.last.get(stream)
        if prev is not None and seq <= prev:
            self.refused += 1
            return False
        if prev is not None and seq > prev + 1:
            self.gaps += seq - prev - 1
        self.last[stream] = seq
        return True

    def reset(self, stream: str | None = None) -> None:
        """Forget a stream's last number (its publisher restarted)."""
        if stream is None:
            self.last.clear()
        else:
            self.last.pop(stream, None)
