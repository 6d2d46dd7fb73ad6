"""Byte-level mutations of valid packets, drawn from one ``random.Random`` per case (deterministic for a seed).

Every fuzz target builds valid packets with its own encoder and hands them here to be broken the ways a wire,
a buggy peer or an attacker breaks them: cut short, extended, bits flipped, bytes overwritten, a field
replaced by an extreme or non-finite number (float64 / float32 / integer, either byte order), two packets
spliced; or it asks for random bytes outright.
"""

from __future__ import annotations

import bisect
import itertools
import math
import random
import struct
from typing import ClassVar

import numpy as np

__all__ = ["EXTREME_FLOATS", "KINDS", "Mutator"]

# the mutation kinds, in the order their counts are reported
KINDS: tuple[str, ...] = ("valid", "random", "truncated", "extended", "bit_flip", "byte_set", "extreme_number",
                          "spliced", "structured")

EXTREME_FLOATS: tuple[float, ...] = (
    math.nan, -math.nan, math.inf, -math.inf, 1.7976931348623157e308, -1.7976931348623157e308, 5e-324, -0.0,
    1e300, -1e300, 2.0 ** 53 + 1, 2.0 ** 64, 3.4028234663852886e38, 1e39, -1e39, 1e-45, 1e18, -1e18)
_INT_EXTREMES = {1: (0, 0x7F, 0x80, 0xFF), 2: (0, 0x7FFF, 0x8000, 0xFFFF),
                 4: (0, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF), 8: (0, (1 << 63) - 1, 1 << 63, (1 << 64) - 1)}
# (weight, kind) of mutate(); "structured" cases come from the targets themselves
_WEIGHTS = (("valid", 4), ("random", 10), ("truncated", 16), ("extended", 10), ("bit_flip", 20),
            ("byte_set", 10), ("extreme_number", 24), ("spliced", 6))


class Mutator:
    """Mutations of byte strings. ``rng`` is the case's own generator (one per case: cases replay alone)."""

    _KINDS: ClassVar[tuple[str, ...]] = tuple(k for k, _ in _WEIGHTS)
    _CUMULATIVE: ClassVar[tuple[int, ...]] = tuple(itertools.accumulate(w for _, w in _WEIGHTS))

    def __init__(self, rng: random.Random, index: int = 0) -> None:
        self.rng = rng
        self.index = index  # the case's index in its run

    @classmethod
    def for_case(cls, seed: int, index: int) -> Mutator:
        return cls(random.Random(seed * 0x9E3779B97F4A7C15 + index), index)

    # -- draws ----------------------------------------------------------------------------------------
    def integer(self, low: int, high: int) -> int:
        """Uniform in [low, high] (inclusive)."""
        return self.rng.randint(low, high)

    def chance(self, p: float) -> bool:
        return self.rng.random() < p

    def choice(self, options):
        return options[self.rng.randrange(len(options))]

    def normal(self, n: int, scale: float = 1.0) -> np.ndarray:
        """``n`` normal draws times ``scale``, as float64."""
        gauss = self.rng.gauss
        return np.array([gauss(0.0, 1.0) * scale for _ in range(n)], dtype=np.float64)

    def bytes(self, n: int) -> bytes:
        return self.rng.randbytes(n)

    def extreme_float(self) -> float:
        return float(self.choice(EXTREME_FLOATS))

    def random_bytes(self, max_len: int) -> bytes:
        """Random bytes of a length that favours short packets (most headers are checked first)."""
        n = self.integer(0, max_len) if self.chance(0.3) else self.integer(0, min(max_len, 64))
        return self.rng.randbytes(n)

    # -- mutations ------------------------------------------------------------------------------------
    def truncate(self, data: bytes) -> bytes:
        return data[:self.integer(0, len(data) - 1)] if data else data

    def extend(self, data: bytes) -> bytes:
        extra = self.rng.randbytes(self.integer(1, 16) if self.chance(0.8) else self.integer(17, 512))
        return data + extra if self.chance(0.7) else extra + data

    def bit_flip(self, data: bytes) -> bytes:
        if not data:
            return data
        out = bytearray(data)
        for _ in range(self.integer(1, 4)):
            i = self.integer(0, len(out) - 1)
            out[i] ^= 1 << self.integer(0, 7)
        return bytes(out)

    def byte_set(self, data: bytes) -> bytes:
        if not data:
            return data
        out = bytearray(data)
        for _ in range(self.integer(1, 3)):
            out[self.integer(0, len(out) - 1)] = self.choice((0x00, 0x01, 0x7F, 0x80, 0xFF, self.integer(0, 255)))
        return bytes(out)

    def extreme_number(self, data: bytes, offset: int | None = None) -> bytes:
        """One field overwritten by an extreme value: a float64 / float32 (NaN, inf, 1e308, denormals) or the
        smallest / largest integer of 1, 2, 4 or 8 bytes, little- or big-endian, at ``offset`` (random if None)."""
        width = self.choice((8, 8, 4, 4, 2, 1))
        if len(data) < width:
            return self.bit_flip(data)
        at = self.integer(0, len(data) - width) if offset is None else min(max(0, offset), len(data) - width)
        order = "<" if self.chance(0.75) else ">"
        if width >= 4 and self.chance(0.6):
            raw = struct.pack(order + ("d" if width == 8 else "f"), self._float_for(width))
        else:
            raw = self.choice(_INT_EXTREMES[width]).to_bytes(width, "little" if order == "<" else "big")
        return data[:at] + raw + data[at + width:]

    def _float_for(self, width: int) -> float:
        v = self.extreme_float()
        if width == 4 and math.isfinite(v) and abs(v) > 3.4028234663852886e38:
            return math.copysign(math.inf, v)  # what a float32 field can hold of it
        return v

    def splice(self, a: bytes, b: bytes) -> bytes:
        return a[:self.integer(0, len(a))] + b[self.integer(0, len(b)):]

    def mutate(self, valid: bytes, other: bytes | None = None, *, max_random: int = 256) -> tuple[str, bytes]:
        """One case from a valid packet: (kind, bytes); ``other`` is a second valid packet for splices."""
        kind = self._KINDS[bisect.bisect_right(self._CUMULATIVE, self.rng.random() * self._CUMULATIVE[-1])]
        if kind == "valid":
            return kind, valid
        if kind == "random":
            return kind, self.random_bytes(max_random)
        if kind == "truncated":
            return kind, self.truncate(valid)
        if kind == "extended":
            return kind, self.extend(valid)
        if kind == "bit_flip":
            return kind, self.bit_flip(valid)
        if kind == "byte_set":
            return kind, self.byte_set(valid)
        if kind == "extreme_number":
            data = valid
            for _ in range(self.integer(1, 2)):
                data = self.extreme_number(data)
            return kind, data
        return kind, self.splice(valid, other if other is not None else valid)
