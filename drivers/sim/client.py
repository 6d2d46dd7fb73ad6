"""One pybullet physics client, with every pybullet function bound to it.

``client.stepSimulation()`` is ``pybullet.stepSimulation(physicsClientId=client.id)``. The functions are bound
once, when the client is made; pybullet's own constants (``p.TORQUE_CONTROL`` ...) are read from the module.
"""

from __future__ import annotations

import functools
import types
from typing import Any

import pybullet as p

__all__ = ["PhysicsClient"]


class PhysicsClient:
    """A pybullet physics client (``p.DIRECT`` or ``p.GUI``) whose attributes are pybullet's functions."""

    def __init__(self, mode: int) -> None:
        self.id = p.connect(mode)
        if self.id < 0:
            raise RuntimeError("pybullet: cannot open a physics client")
        for name, fn in vars(p).items():
            if isinstance(fn, types.BuiltinFunctionType) and not name.startswith("_") and name != "connect":
                setattr(self, name, _bind(fn, self.id))


def _bind(fn: Any, client: int) -> Any:
    # pybullet's functions default to client 0: for it the plain function is already the bound one
    return fn if client == 0 else functools.partial(fn, physicsClientId=client)
