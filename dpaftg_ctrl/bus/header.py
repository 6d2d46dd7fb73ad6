"""The header every bus message starts with, the message kinds and the checks shared by every decoder
(``dpaftg_ctrl.bus.codec`` has the messages).

Header (32 bytes): magic ``b"DPFT"``, version u8, kind u8, flags u16, sequence u64, stamp f64 (the cell clock
time of the content, s), sent_ns u64 (host monotonic ns at publish: hand-over latency on one machine).
"""

from __future__ import annotations

import enum
import math
import struct
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["HEADER", "MAGIC", "MAX_DOF", "MAX_PLAN_VALUES", "MAX_TASK_BYTES", "MAX_TASK_DEPTH", "MAX_TASK_INT_DIGITS",
           "MAX_TEXT", "VERSION", "DecodeError", "Header", "Kind", "clip_text", "expect_len", "pack_header",
           "peek_header", "read_floats", "read_text"]

MAGIC = b"DPFT"
VERSION = 2  # 2: plans carry their planner session's epoch
HEADER = struct.Struct("<4sBBHQdQ")
MAX_DOF = 64
MAX_PLAN_VALUES = 1 << 16
MAX_TEXT = 1024
MAX_TASK_BYTES = 1 << 16
MAX_TASK_DEPTH = 32
MAX_TASK_INT_DIGITS = 20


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


def pack_header(kind: Kind, seq: int, stamp: float, flags: int = 0, sent_ns: int | None = None) -> bytes:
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


def read_floats(buf: bytes | memoryview, offset: int, n: int, what: str) -> np.ndarray:
    arr = np.frombuffer(buf, dtype="<f8", count=n, offset=offset).astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise DecodeError(f"{what} contains NaN or inf")
    return arr


def expect_len(buf: bytes | memoryview, n: int, what: str) -> None:
    if len(buf) != n:
        raise DecodeError(f"{what}: expected {n} bytes, got {len(buf)}")


def read_text(raw: bytes, what: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DecodeError(f"{what} is not UTF-8: {exc}") from None


def clip_text(text: str) -> bytes:
    raw = text.encode("utf-8")[:MAX_TEXT]
    return raw.decode("utf-8", "ignore").encode("utf-8")
