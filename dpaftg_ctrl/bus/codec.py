"""Compact binary messages of the bus: fixed-layout little-endian records behind a common header.

The header, the kinds and the shared checks are ``bus.header``, the task message ``bus.task_msg`` (both
re-exported here). Header (32 bytes): magic ``b"DPFT"``, version u8, kind u8, flags u16, sequence u64, stamp
f64 (the cell clock time of the content, s), sent_ns u64 (host monotonic ns at publish: hand-over latency on
one machine).

Every ``decode`` validates the whole record (length, magic, version, kind, counts within bounds, finite
values, UTF-8 text) and raises :class:`DecodeError` with the reason; a value from the bus is never used
unchecked. :class:`SequenceCheck` refuses repeated or older sequence numbers per stream.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from dpaftg_ctrl.bus.header import (
    HEADER,
    MAGIC,
    MAX_DOF,
    MAX_PLAN_VALUES,
    MAX_TASK_BYTES,
    MAX_TASK_DEPTH,
    MAX_TASK_INT_DIGITS,
    MAX_TEXT,
    VERSION,
    DecodeError,
    Header,
    Kind,
    clip_text,
    expect_len,
    pack_header,
    peek_header,
    read_floats,
    read_text,
)
from dpaftg_ctrl.bus.task_msg import TaskMsg
from dpaftg_ctrl.types import SafetyEvent, SafetyEventKind, Severity

__all__ = [
    "HEADER",
    "MAGIC",
    "MAX_DOF",
    "MAX_PLAN_VALUES",
    "MAX_TASK_BYTES",
    "MAX_TASK_DEPTH",
    "MAX_TASK_INT_DIGITS",
    "MAX_TEXT",
    "STATUS_FILTER_ACTIVE",
    "STATUS_HOLDING",
    "STATUS_STOPPED",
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
        return pack_header(self.kind, self.seq, self.stamp, self.flags) + _U16.pack(v.shape[0]) + v.tobytes()

    @classmethod
    def decode(cls, buf: bytes | memoryview, kind: Kind = Kind.COMMAND) -> VectorMsg:
        h = peek_header(buf, kind)
        if len(buf) < HEADER.size + 2:
            raise DecodeError("vector message without a length")
        (n,) = _U16.unpack_from(buf, HEADER.size)
        if not 0 < n <= MAX_DOF:
            raise DecodeError(f"vector length {n} outside 1..{MAX_DOF}")
        expect_len(buf, HEADER.size + 2 + 8 * n, f"{kind.name} of {n} values")
        return cls(h.seq, h.stamp, read_floats(buf, HEADER.size + 2, n, kind.name), kind, h.flags, h.sent_ns)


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
        return pack_header(Kind.JOINT_STATE, self.seq, self.stamp) + _U16.pack(q.shape[0]) + q.tobytes() + qd.tobytes()

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> JointStateMsg:
        h = peek_header(buf, Kind.JOINT_STATE)
        if len(buf) < HEADER.size + 2:
            raise DecodeError("joint state without a dof count")
        (n,) = _U16.unpack_from(buf, HEADER.size)
        if not 0 < n <= MAX_DOF:
            raise DecodeError(f"dof {n} outside 1..{MAX_DOF}")
        expect_len(buf, HEADER.size + 2 + 16 * n, f"joint state of {n} joints")
        off = HEADER.size + 2
        return cls(h.seq, h.stamp, read_floats(buf, off, n, "q"), read_floats(buf, off + 8 * n, n, "qd"), h.sent_ns)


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
        return pack_header(Kind.WRENCH, self.seq, self.stamp) + w.tobytes()

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> WrenchMsg:
        h = peek_header(buf, Kind.WRENCH)
        expect_len(buf, HEADER.size + _WRENCH.size, "wrench")
        return cls(h.seq, h.stamp, read_floats(buf, HEADER.size, 6, "wrench"), h.sent_ns)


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
        return pack_header(Kind.GRIPPER, self.seq, self.stamp) + _GRIPPER.pack(*vals, int(bool(self.grasped)))

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> GripperMsg:
        h = peek_header(buf, Kind.GRIPPER)
        expect_len(buf, HEADER.size + _GRIPPER.size, "gripper state")
        width, vel, force, grasped = _GRIPPER.unpack_from(buf, HEADER.size)
        if not all(math.isfinite(v) for v in (width, vel, force)):
            raise DecodeError("gripper state contains NaN or inf")
        if grasped > 1:
            raise DecodeError(f"gripper grasped flag {grasped} is not 0 or 1")
        return cls(h.seq, h.stamp, width, vel, force, bool(grasped), h.sent_ns)


_PLAN = struct.Struct("<QiB3x4I")


@dataclass(frozen=True, slots=True)
class PlanMsg:
    """A plan: ``stamp`` = its observation time on the control node's clock, payload up to 4-D, skill index.

    ``epoch`` names the planner session that sent it (a random 64-bit number drawn when the session starts):
    sequence numbers only have to increase within one epoch, so a plan numbered 2**64 - 1 (by a bug, a
    corrupted counter or another sender) cannot lock out the plans of a later session.
    """

    seq: int
    stamp: float
    payload: np.ndarray
    skill: int = -1
    sent_ns: int = 0
    epoch: int = 0

    def encode(self) -> bytes:
        p = np.ascontiguousarray(self.payload, dtype="<f8")
        if p.ndim > 4:
            raise ValueError(f"plan payload of {p.ndim} dimensions (at most 4)")
        if p.size > MAX_PLAN_VALUES:
            raise ValueError(f"plan payload of {p.size} values (at most {MAX_PLAN_VALUES})")
        if not np.all(np.isfinite(p)):
            raise ValueError("plan payload contains NaN or inf")
        shape = (*p.shape, *([0] * (4 - p.ndim)))
        if not 0 <= self.epoch < 1 << 64:
            raise ValueError(f"plan epoch {self.epoch} outside 0..2**64-1")
        return (pack_header(Kind.PLAN, self.seq, self.stamp) + _PLAN.pack(self.epoch, int(self.skill), p.ndim, *shape)
                + p.tobytes())

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> PlanMsg:
        h = peek_header(buf, Kind.PLAN)
        if len(buf) < HEADER.size + _PLAN.size:
            raise DecodeError("plan message shorter than its layout")
        epoch, skill, ndim, *dims = _PLAN.unpack_from(buf, HEADER.size)
        if not 1 <= ndim <= 4:  # the encoder writes a scalar as one value of shape (1,)
            raise DecodeError(f"plan payload of {ndim} dimensions (1 to 4)")
        if any(d != 0 for d in dims[ndim:]):
            raise DecodeError("plan shape has sizes beyond its dimensions")
        shape = tuple(dims[:ndim])
        if any(d > MAX_PLAN_VALUES for d in shape):  # (0, 2**32-1, ...) holds no value yet no array can have it
            raise DecodeError(f"plan shape {shape} has a size beyond {MAX_PLAN_VALUES}")
        n = math.prod(shape)
        if n > MAX_PLAN_VALUES:
            raise DecodeError(f"plan payload of {n} values (at most {MAX_PLAN_VALUES})")
        expect_len(buf, HEADER.size + _PLAN.size + 8 * n, f"plan of shape {shape}")
        payload = read_floats(buf, HEADER.size + _PLAN.size, n, "plan payload").reshape(shape)
        return cls(h.seq, h.stamp, payload, skill, h.sent_ns, epoch)


_KINDS = list(SafetyEventKind)
_EVENT = struct.Struct("<BBHH")


@dataclass(frozen=True, slots=True)
class EventMsg:
    seq: int
    event: SafetyEvent
    sent_ns: int = 0

    def encode(self) -> bytes:
        e = self.event
        source, message = clip_text(e.source), clip_text(e.message)
        body = _EVENT.pack(int(e.severity), _KINDS.index(e.kind), len(source), len(message))
        return pack_header(Kind.EVENT, self.seq, e.stamp) + body + source + message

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
        expect_len(buf, off + n_src + n_msg, "event")
        raw = bytes(buf)
        source = read_text(raw[off:off + n_src], "event source")
        message = read_text(raw[off + n_src:off + n_src + n_msg], "event message")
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
        reason = clip_text(self.reason)
        return (pack_header(Kind.ESTOP, self.seq, self.stamp) + _ESTOP.pack(int(bool(self.engaged)), len(reason))
                + reason)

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
        expect_len(buf, off + n, "e-stop")
        return cls(h.seq, h.stamp, bool(engaged), read_text(bytes(buf)[off:off + n], "e-stop reason"), h.sent_ns)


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
        return pack_header(Kind.STATUS, self.seq, self.stamp) + _STATUS.pack(
            self.tick, self.skill, self.plan_version, self.flags, age, self.tick_cost)

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> StatusMsg:
        h = peek_header(buf, Kind.STATUS)
        expect_len(buf, HEADER.size + _STATUS.size, "status")
        tick, skill, version, flags, age, cost = _STATUS.unpack_from(buf, HEADER.size)
        if not (math.isfinite(age) and math.isfinite(cost)):
            raise DecodeError("status contains NaN or inf")
        return cls(h.seq, h.stamp, tick, skill, version, flags, age, cost, h.sent_ns)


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
    """Per-stream sequence numbers: a repeated or older one is refused, a gap is counted.

    With an ``epoch`` (the sender's session, see :class:`PlanMsg`) the numbers are compared within one epoch
    only: a message of another epoch starts that stream afresh (a restarted sender), so no number a stream
    has seen can lock out a later session. Within an epoch a jump of more than ``max_jump`` is refused too
    (the sender counts on by one per message; such a jump is a corrupt or foreign number, and accepting it
    would lock out the rest of the session).
    """

    last: dict[str, int] = field(default_factory=dict)
    gaps: int = 0
    refused: int = 0
    max_jump: int | None = None
    epochs: dict[str, int] = field(default_factory=dict)
    new_epochs: int = 0  # sender sessions started after the first

    def accept(self, stream: str, seq: int, epoch: int | None = None) -> bool:
        if epoch is not None and self.epochs.get(stream) != epoch:
            if stream in self.epochs:
                self.new_epochs += 1
            self.epochs[stream] = epoch
            self.last[stream] = seq
            return True
        prev = self.last.get(stream)
        if prev is not None and seq <= prev:
            self.refused += 1
            return False
        if prev is not None and self.max_jump is not None and seq - prev > self.max_jump:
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
            self.epochs.clear()
        else:
            self.last.pop(stream, None)
            self.epochs.pop(stream, None)
