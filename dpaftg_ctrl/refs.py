"""References by name: ``"package.module:attribute.path"`` resolved to the object it names, imported on use.

The tables of the registry (drivers, their emulators, policies, trainers) and the runtime's default safety
shield name their code this way, so that importing the core, or ``dpaftg --help``, imports no driver, policy
or safety code, and the core never imports those packages statically (docs/architecture.md).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["Ref", "resolve"]

Ref = str  # "package.module:attribute.path"


def resolve(ref: Ref | Any) -> Any:
    """The object ``ref`` names (``"module:attr"`` or ``"module:Class.method"``); a non-string is returned as
    it is, so a table row may hold the object itself. Raises ``ValueError`` for a string without ``:``,
    ``ImportError`` / ``AttributeError`` when the module or an attribute is missing."""
    if not isinstance(ref, str):
        return ref
    module, sep, attr = ref.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"'{ref}' is not a reference of the form 'package.module:attribute'")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj
