"""The task message: what the task looks like to a human demonstrator, as bounded JSON on the bus."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from dpaftg_ctrl.bus.header import (
    HEADER,
    MAX_TASK_BYTES,
    MAX_TASK_DEPTH,
    MAX_TASK_INT_DIGITS,
    DecodeError,
    Kind,
    pack_header,
    peek_header,
    read_text,
)

__all__ = ["TaskMsg"]


def _refuse_constant(name: str) -> float:
    raise DecodeError(f"task context contains {name}")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # 1e999 parses to inf
        raise DecodeError(f"task context number {text[:40]} is not finite")
    return value


def _bounded_int(text: str) -> int:
    digits = len(text) - text.startswith("-")
    if digits > MAX_TASK_INT_DIGITS:  # (Python refuses beyond 4300 digits with a ValueError of its own)
        raise DecodeError(f"task context integer of {digits} digits (at most {MAX_TASK_INT_DIGITS})")
    return int(text)


def _depth(value: object) -> int:
    """Nesting depth of decoded JSON, without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, (dict, list)):
            deepest = max(deepest, d)
            stack.extend((c, d + 1) for c in (v.values() if isinstance(v, dict) else v))
    return deepest


def _parse_task(text: str) -> dict:
    try:
        context = json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float,
                             parse_int=_bounded_int)
    except json.JSONDecodeError as exc:
        raise DecodeError(f"task context is not JSON: {exc}") from None
    except RecursionError:  # the parser recurses per level: it gives up at the interpreter's limit (~1000)
        raise DecodeError(f"task context nested deeper than {MAX_TASK_DEPTH}") from None
    if not isinstance(context, dict):
        raise DecodeError(f"task context is a JSON {type(context).__name__}, not an object")
    if _depth(context) > MAX_TASK_DEPTH:
        raise DecodeError(f"task context nested deeper than {MAX_TASK_DEPTH}")
    return context


@dataclass(frozen=True, slots=True)
class TaskMsg:
    """What the task looks like to a human demonstrator (a simulated cell's ``task_context``: workpiece
    polygon, pose, lifted edges), for a planner in another process. A JSON object of finite numbers,
    strings, booleans, lists and objects, at most ``MAX_TASK_BYTES``, nested at most ``MAX_TASK_DEPTH`` deep,
    integers of at most ``MAX_TASK_INT_DIGITS`` digits."""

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
        try:
            _parse_task(body.decode("utf-8"))  # what the receiver would refuse is refused here, at the sender
        except DecodeError as exc:
            raise ValueError(f"task context cannot go on the bus: {exc}") from None
        return pack_header(Kind.TASK, self.seq, self.stamp) + body

    @classmethod
    def decode(cls, buf: bytes | memoryview) -> TaskMsg:
        h = peek_header(buf, Kind.TASK)
        n = len(buf) - HEADER.size
        if n > MAX_TASK_BYTES:
            raise DecodeError(f"task context of {n} bytes exceeds {MAX_TASK_BYTES}")
        text = read_text(bytes(buf)[HEADER.size:], "task context")
        return cls(h.seq, h.stamp, _parse_task(text), h.sent_ns)
