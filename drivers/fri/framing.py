"""Datagram framing per FRI version.

FRI 1.x and 2.5 send the bare protobuf message. FRI 2.7 frames every datagram, both ways, as
``[u32 LE length N][N protobuf bytes][u32 LE CRC-32 of those N bytes]`` (zlib's CRC-32), as its SDK's
decoder reads it (``pb_decode_fixed32`` length, message, ``pb_decode_fixed32`` checksum).
"""

from __future__ import annotations

import struct
import zlib

from dpaftg_ctrl.drivers.fri.messages import MAX_DATAGRAM, DecodeError, traits

__all__ = ["FramingError", "frame", "pack_datagram", "unframe", "unpack_datagram"]

_U32 = struct.Struct("<I")


class FramingError(DecodeError):
    """A 2.7 datagram whose length or CRC does not match, or any datagram over the size limit."""


def frame(payload: bytes) -> bytes:
    return _U32.pack(len(payload)) + payload + _U32.pack(zlib.crc32(payload) & 0xFFFFFFFF)


def unframe(datagram: bytes) -> bytes:
    if len(datagram) < 8:
        raise FramingError(f"2.7 frame: {len(datagram)} bytes, shorter than length + CRC")
    (length,) = _U32.unpack_from(datagram, 0)
    if length != len(datagram) - 8:
        raise FramingError(f"2.7 frame: length field {length} but {len(datagram) - 8} payload bytes")
    payload = datagram[4:4 + length]
    (crc,) = _U32.unpack_from(datagram, 4 + length)
    if crc != zlib.crc32(payload) & 0xFFFFFFFF:
        raise FramingError(f"2.7 frame: CRC {crc:#010x} does not match the payload's {zlib.crc32(payload):#010x}")
    return payload


def pack_datagram(payload: bytes, version: str) -> bytes:
    """The datagram to send for a message's protobuf bytes; refuses anything over 1500 bytes."""
    datagram = frame(payload) if traits(version).framed else payload
    if len(datagram) > MAX_DATAGRAM:
        raise ValueError(f"FRI datagram of {len(datagram)} bytes exceeds {MAX_DATAGRAM}")
    return datagram


def unpack_datagram(datagram: bytes, version: str) -> bytes:
    """The protobuf bytes of a received datagram; raises :class:`FramingError` when it cannot be one."""
    if len(datagram) > MAX_DATAGRAM:
        raise FramingError(f"datagram of {len(datagram)} bytes exceeds {MAX_DATAGRAM}")
    return unframe(datagram) if traits(version).framed else datagram
