"""ATI Net F/T / Axia Raw Data Transfer (RDT) wire format: pure encode/decode, no I/O.

RDT runs over UDP, port 49152. The host sends an 8-byte request, big-endian::

    uint16 header = 0x1234 | uint16 command | uint32 sample_count (0 = stream until stopped)

and the sensor answers with 36-byte big-endian records (several per datagram in buffered mode)::

    uint32 rdt_sequence | uint32 ft_sequence | uint32 status | int32 Fx Fy Fz Tx Ty Tz (counts)

``rdt_sequence`` counts RDT records sent (loss and reordering show up there), ``ft_sequence`` the sensor's
internal samples. Counts become newtons and newton-metres by dividing by the calibration's counts per force
and counts per torque. The status word bits are those of the Axia manual (9610-05-Ethernet Axia, table 4.7);
bit 31 is set whenever any error is.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

__all__ = [
    "RDT_HEADER",
    "RDT_PORT",
    "RECORD_SIZE",
    "REQUEST_SIZE",
    "RdtCommand",
    "RdtDecodeError",
    "RdtRecord",
    "RdtRequest",
    "SequenceTracker",
    "StatusBit",
    "decode_records",
    "decode_request",
    "decode_status",
    "encode_record",
    "encode_request",
]

RDT_PORT = 49152
RDT_HEADER = 0x1234
_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">III6i")
REQUEST_SIZE = _REQUEST.size  # 8
RECORD_SIZE = _RECORD.size  # 36
UINT32 = 1 << 32


class RdtDecodeError(ValueError):
    """A datagram that is not a valid RDT request or record (wrong size, header or command)."""


class RdtCommand(enum.IntEnum):
    STOP = 0x0000
    START_REALTIME = 0x0002  # one record per datagram at the RDT rate
    START_BUFFERED = 0x0003  # rdt_buffer_size records per datagram
    START_MULTI_UNIT = 0x0004
    RESET_THRESHOLD_LATCH = 0x0041
    SET_SOFTWARE_BIAS = 0x0042  # the sensor's own bias ("device bias")


class StatusBit(enum.IntFlag):
    TEMPERATURE = 1 << 0
    SUPPLY_VOLTAGE = 1 << 1
    BROKEN_GAGE = 1 << 2
    BUSY = 1 << 3
    OTHER = 1 << 5
    MONITOR_CONDITION_LATCHED = 1 << 16
    GAGE_OUT_OF_RANGE = 1 << 27
    SIMULATED_ERROR = 1 << 28
    CALIBRATION_CHECKSUM = 1 << 29
    FT_OUT_OF_RANGE = 1 << 30
    ANY_ERROR = 1 << 31


def decode_status(status: int) -> list[str]:
    """Names of the bits set in a status word (unknown bits as ``bit<N>``); [] when healthy."""
    known = {int(b): str(b.name).lower() for b in StatusBit}
    return [known.get(1 << bit, f"bit{bit}") for bit in range(32) if status & (1 << bit)]


@dataclass(frozen=True, slots=True)
class RdtRequest:
    command: int
    sample_count: int = 0


@dataclass(frozen=True, slots=True)
class RdtRecord:
    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]

    @property
    def error(self) -> bool:
        return bool(self.status & StatusBit.ANY_ERROR)


def encode_request(command: int, sample_count: int = 0) -> bytes:
    if not 0 <= command <= 0xFFFF or not 0 <= sample_count < UINT32:
        raise ValueError(f"RDT request out of range: command {command}, sample_count {sample_count}")
    return _REQUEST.pack(RDT_HEADER, command, sample_count)


def decode_request(data: bytes) -> RdtRequest:
    if len(data) != REQUEST_SIZE:
        raise RdtDecodeError(f"RDT request must be {REQUEST_SIZE} bytes, got {len(data)}")
    header, command, count = _REQUEST.unpack(data)
    if header != RDT_HEADER:
        raise RdtDecodeError(f"RDT request header 0x{header:04x} != 0x{RDT_HEADER:04x}")
    return RdtRequest(command, count)


def encode_record(rdt_sequence: int, ft_sequence: int, status: int, counts: tuple[int, ...] | list[int]) -> bytes:
    if len(counts) != 6:
        raise ValueError(f"RDT record needs 6 counts, got {len(counts)}")
    return _RECORD.pack(rdt_sequence % UINT32, ft_sequence % UINT32, status % UINT32, *(int(c) for c in counts))


def decode_records(data: bytes) -> list[RdtRecord]:
    """All records of one datagram (one in real-time mode, several in buffered mode)."""
    n = len(data)
    if n == 0 or n % RECORD_SIZE:
        raise RdtDecodeError(f"RDT datagram of {n} bytes is not a whole number of {RECORD_SIZE}-byte records")
    out = []
    for offset in range(0, n, RECORD_SIZE):
        rdt_seq, ft_seq, status, *counts = _RECORD.unpack_from(data, offset)
        out.append(RdtRecord(rdt_seq, ft_seq, status, tuple(counts)))  # type: ignore[arg-type]
    return out


class SequenceTracker:
    """Classifies each rdt_sequence against the newest seen, modulo 2**32.

    ``classify(seq)`` returns ``("new", gap)`` for a newer sequence (``gap`` = records skipped, remembered as
    missing), ``("late", 0)`` for a missing one arriving out of order (reordered: one fewer lost),
    ``("duplicate", 0)`` for an older one already seen, and ``("implausible", 0)`` for a jump of more than
    ``max_gap`` either way (a stray or corrupt datagram, not a loss of thousands). After ``resync_after``
    rejects in a row the tracker follows the stream again (``("resync", 0)``): a corrupt record that slipped
    through as "new" cannot blind the driver to the real stream for longer than that.
    A sensor restart resets the sequence: call :meth:`reset` when (re)starting the stream.
    """

    def __init__(self, max_gap: int = 1000, resync_after: int = 20) -> None:
        self.max_gap = max_gap
        self.resync_after = resync_after
        self.last: int | None = None
        self._missing: set[int] = set()
        self._rejects = 0

    def reset(self) -> None:
        self.last = None
        self._missing.clear()
        self._rejects = 0

    def classify(self, seq: int) -> tuple[str, int]:
        if self.last is None:
            self.last = seq
            return "new", 0
        delta = (seq - self.last) % UINT32
        if 0 < delta <= self.max_gap:
            if delta > 1:
                if len(self._missing) > 4 * self.max_gap:
                    self._missing.clear()  # bounded memory; such old records would be dropped anyway
                self._missing.update((self.last + k) % UINT32 for k in range(1, delta))
            self.last = seq
            self._rejects = 0
            return "new", delta - 1
        if seq in self._missing:
            self._missing.discard(seq)
            return "late", 0
        self._rejects += 1
        if self._rejects >= self.resync_after:
            self.last = seq
            self._missing.clear()
            self._rejects = 0
            return "resync", 0
        if delta == 0 or UINT32 - delta <= self.max_gap:
            return "duplicate", 0
        return "implausible", 0
