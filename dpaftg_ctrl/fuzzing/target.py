"""What a fuzz target is: a codec (and the protocol logic behind it) with one documented refusal type.

A target generates one case from the case's own :class:`~dpaftg_ctrl.fuzzing.mutate.Mutator` and runs it.
``run`` returns normally when the input was accepted (and the target's checks of what was decoded held:
finite numbers, a re-encodable message, commands within limits), raises one of ``documented`` when the codec
refused it as documented, and raises :class:`FuzzCheckError` when an accepted input broke a check. Anything
else that escapes is a defect of the codec: an exception outside its documented error type.
"""

from __future__ import annotations

import abc
import importlib
from dataclasses import dataclass
from typing import Any, ClassVar

from dpaftg_ctrl.fuzzing.mutate import Mutator

__all__ = ["TARGETS", "Case", "FuzzCheckError", "FuzzTarget", "load_target"]

# name -> "module:attribute" (imported only when that target runs: drivers stay out of the core's imports)
TARGETS: dict[str, str] = {
    "bus": "dpaftg_ctrl.fuzzing.bus:BusCodecTarget",
    "fri": "dpaftg_ctrl.drivers.fri.fuzz:FriTarget",
    "rdt": "dpaftg_ctrl.drivers.ati.fuzz:RdtTarget",
    "can": "dpaftg_ctrl.drivers.can_gripper.fuzz:CanTarget",
}


class FuzzCheckError(AssertionError):
    """An input the codec accepted although what it decoded breaks a documented property."""


@dataclass(frozen=True)
class Case:
    """One generated input: its mutation kind (``mutate.KINDS``) and the data (bytes, or a target's own type)."""

    kind: str
    data: Any


class FuzzTarget(abc.ABC):
    name: ClassVar[str]
    documented: ClassVar[tuple[type[BaseException], ...]]  # the codec's documented refusal type(s)
    description: ClassVar[str] = ""

    def setup(self) -> None:  # noqa: B027 - most targets need nothing once per worker
        """Once per worker process, before the first case."""

    @abc.abstractmethod
    def generate(self, mut: Mutator) -> Case: ...

    @abc.abstractmethod
    def run(self, case: Case) -> None: ...

    def describe(self, case: Case) -> str:
        """The case for a report (hex of its bytes, shortened)."""
        data = case.data
        if isinstance(data, (bytes, bytearray)):
            return _hex(bytes(data))
        if isinstance(data, (list, tuple)):
            return " | ".join(self.describe(Case(case.kind, d)) for d in data)
        return repr(data)[:300]


def _hex(data: bytes, limit: int = 160) -> str:
    text = data[:limit].hex()
    return text + (f"... ({len(data)} bytes)" if len(data) > limit else "")


def load_target(spec: str) -> FuzzTarget:
    """A target by name (``TARGETS``) or by "module:attribute"."""
    ref = TARGETS.get(spec, spec)
    module, sep, attr = ref.partition(":")
    if not sep:
        raise ValueError(f"unknown fuzz target '{spec}' (known: {sorted(TARGETS)}, or module:attribute)")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    target = obj()
    if not isinstance(target, FuzzTarget):
        raise TypeError(f"{ref} is not a FuzzTarget")
    return target
