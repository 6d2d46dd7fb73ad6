"""The reply's fast encoder: the command message has a fixed layout, so the joint doubles are patched into a
preallocated template instead of re-encoding the message field by field.

``CommandEncoder.encode(seq, reflected, q)`` returns exactly the bytes of
``pack_datagram(encode_command(CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, seq, reflected),
CommandData(joint_position=q) or None), version, dof), version)`` (tested byte for byte): only the two
sequence counters are varints of varying length; the command data (``dof`` keys ``0x09`` + 8 bytes) is
constant in size.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence

from dpaftg_ctrl.drivers.fri.messages import COMMAND_MESSAGE_ID, MAX_DATAGRAM, traits
from dpaftg_ctrl.drivers.fri.wire import encode_varint

__all__ = ["CommandEncoder"]

_DOUBLE = struct.Struct("<d")
_U32 = struct.Struct("<I")
# MessageHeader: messageIdentifier (field 1, varint) then sequenceCounter's key (field 2, varint)
_HEADER_PREFIX = b"\x08" + encode_varint(COMMAND_MESSAGE_ID) + b"\x10"
_REFLECTED_KEY = b"\x18"
_SMALL = [bytes((i,)) for i in range(128)]


def _varint32(value: int) -> bytes:
    return _SMALL[value] if value < 128 else encode_varint(value)  # the counters are nearly always one byte


class CommandEncoder:
    def __init__(self, version: str, dof: int) -> None:
        self.framed = traits(version).framed
        self.dof = dof
        joints = b"".join(b"\x09" + bytes(8) for _ in range(dof))  # JointValues, one key per joint
        joint_field = b"\x0a" + encode_varint(len(joints)) + joints  # commandData.jointPosition (1)
        self._prefix_len = 1 + len(encode_varint(len(joint_field))) + 1 + len(encode_varint(len(joints)))
        self._data = bytearray(b"\x12" + encode_varint(len(joint_field)) + joint_field)  # commandData (2)
        self._offsets = [self._prefix_len + 9 * i + 1 for i in range(dof)]
        if 2 + 16 + len(self._data) + 8 > MAX_DATAGRAM:
            raise ValueError(f"a command for {dof} joints does not fit a datagram")

    def encode(self, seq: int, reflected: int, q: Sequence[float] | None) -> bytes:
        """The datagram of a reply; ``q`` the joint positions to command, or None for a bare header."""
        header = _HEADER_PREFIX + _varint32(seq & 0xFFFFFFFF) + _REFLECTED_KEY + _varint32(reflected & 0xFFFFFFFF)
        msg = b"\x0a" + _SMALL[len(header)] + header
        if q is not None:
            if len(q) != self.dof:
                raise ValueError(f"command jointPosition: expected {self.dof} joint values, got {len(q)}")
            data = self._data
            pack = _DOUBLE.pack_into
            for off, v in zip(self._offsets, q, strict=True):
                pack(data, off, v)
            msg += data
        if self.framed:
            return _U32.pack(len(msg)) + msg + _U32.pack(zlib.crc32(msg) & 0xFFFFFFFF)
        return msg
