"""Protobuf wire-format primitives (proto2), hand-rolled: varint, fixed64 / fixed32, length-delimited.

Only what the FRI messages need. Encoding helpers return ``bytes`` for one field (key + value) so that a
message is the concatenation of its fields in ascending field number, as nanopb writes them. Decoding walks a
buffer field by field (:func:`iter_fields`) and raises :class:`WireError` on anything malformed (truncation,
over-long varints, wire types FRI never uses); unknown fields are the caller's to skip.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator

__all__ = [
    "FIXED32",
    "FIXED64",
    "LENGTH_DELIMITED",
    "VARINT",
    "WireError",
    "decode_varint",
    "doubles_from",
    "encode_varint",
    "field_bytes",
    "field_double",
    "field_packed_doubles",
    "field_unpacked_doubles",
    "field_varint",
    "iter_fields",
    "key",
    "to_int32",
]

VARINT, FIXED64, LENGTH_DELIMITED, FIXED32 = 0, 1, 2, 5
_MAX_VARINT_BYTES = 10
_DOUBLE = struct.Struct("<d")
_U32 = struct.Struct("<I")

FieldValue = int | bytes


class WireError(ValueError):
    """A buffer that is not valid protobuf wire format."""


def encode_varint(value: int) -> bytes:
    """Base-128 varint of an unsigned 64-bit value; a negative int32/enum is sent as its 64-bit two's complement."""
    if value < 0:
        value += 1 << 64
    if not 0 <= value < 1 << 64:
        raise ValueError(f"varint out of the 64-bit range: {value}")
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def decode_varint(buf: bytes | memoryview, pos: int) -> tuple[int, int]:
    """Decode the varint at ``pos``: (value, position after it)."""
    end = len(buf)
    if pos < end and buf[pos] < 0x80:  # the common one-byte case (keys, enums, small counts)
        return buf[pos], pos + 1
    result = 0
    shift = 0
    for i in range(_MAX_VARINT_BYTES):
        if pos + i >= end:
            raise WireError(f"truncated varint at byte {pos}")
        b = buf[pos + i]
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result & ((1 << 64) - 1), pos + i + 1
        shift += 7
    raise WireError(f"varint longer than {_MAX_VARINT_BYTES} bytes at byte {pos}")


def to_int32(value: int) -> int:
    """Interpret a decoded varint as a signed 32-bit integer (int32 / enum fields)."""
    value &= (1 << 64) - 1
    if value >= 1 << 63:
        value -= 1 << 64
    if not -(1 << 31) <= value < 1 << 31:
        raise WireError(f"value {value} out of the int32 range")
    return value


def key(field: int, wire_type: int) -> bytes:
    if field < 1:
        raise ValueError(f"field numbers start at 1, got {field}")
    return encode_varint((field << 3) | wire_type)


def field_varint(field: int, value: int) -> bytes:
    return key(field, VARINT) + encode_varint(int(value))


def field_double(field: int, value: float) -> bytes:
    return key(field, FIXED64) + _DOUBLE.pack(float(value))


def field_bytes(field: int, payload: bytes) -> bytes:
    """A length-delimited field: a sub-message, a string or a packed array."""
    return key(field, LENGTH_DELIMITED) + encode_varint(len(payload)) + payload


def field_unpacked_doubles(field: int, values: Iterable[float]) -> bytes:
    """A repeated double written one key per element (how the SDK's callbacks write JointValues)."""
    k = key(field, FIXED64)
    return b"".join(k + _DOUBLE.pack(float(v)) for v in values)


def field_packed_doubles(field: int, values: Iterable[float]) -> bytes:
    """A repeated double written packed: one key, a length, then the elements (nanopb's static arrays)."""
    return field_bytes(field, b"".join(_DOUBLE.pack(float(v)) for v in values))


def iter_fields(buf: bytes | memoryview) -> Iterator[tuple[int, int, FieldValue]]:
    """Yield (field number, wire type, value) for each field of a message.

    The value is an ``int`` for varint and fixed32 fields, ``bytes`` for fixed64 (the 8 raw bytes) and
    length-delimited fields. Groups (wire types 3 and 4) do not occur in FRI and are refused.
    """
    view = bytes(buf)
    pos, end = 0, len(view)
    while pos < end:
        b = view[pos]  # keys and most values are one-byte varints: decoded inline, the rest by decode_varint
        if b < 0x80:
            tag, pos = b, pos + 1
        else:
            tag, pos = decode_varint(view, pos)
        field, wire_type = tag >> 3, tag & 7
        if field == 0:
            raise WireError(f"field number 0 at byte {pos}")
        if wire_type == VARINT:
            if pos < end and view[pos] < 0x80:
                value, pos = view[pos], pos + 1
            else:
                value, pos = decode_varint(view, pos)
            yield field, wire_type, value
        elif wire_type == FIXED64:
            if pos + 8 > end:
                raise WireError(f"truncated fixed64 of field {field}")
            yield field, wire_type, view[pos:pos + 8]
            pos += 8
        elif wire_type == LENGTH_DELIMITED:
            if pos < end and view[pos] < 0x80:
                length, pos = view[pos], pos + 1
            else:
                length, pos = decode_varint(view, pos)
            if length > end - pos:
                raise WireError(f"field {field}: length {length} runs past the end ({end - pos} bytes left)")
            yield field, wire_type, view[pos:pos + length]
            pos += length
        elif wire_type == FIXED32:
            if pos + 4 > end:
                raise WireError(f"truncated fixed32 of field {field}")
            yield field, wire_type, _U32.unpack_from(view, pos)[0]
            pos += 4
        else:
            raise WireError(f"field {field}: unsupported wire type {wire_type}")


def doubles_from(wire_type: int, value: FieldValue) -> list[float]:
    """The doubles carried by one occurrence of a repeated double field, packed or not."""
    if wire_type == FIXED64:
        assert isinstance(value, bytes)
        return [_DOUBLE.unpack(value)[0]]
    if wire_type == LENGTH_DELIMITED:
        assert isinstance(value, bytes)
        if len(value) % 8:
            raise WireError(f"packed doubles: length {len(value)} is not a multiple of 8")
        return [v[0] for v in struct.iter_unpack("<d", value)]
    raise WireError(f"a double field arrived with wire type {wire_type}")
