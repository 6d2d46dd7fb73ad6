"""Limits of an integrator's own: a small class in their package, registered through an entry point.

    # pyproject.toml of the integrator's package
    [project.entry-points."dpaftg.limits"]
    keep_out_box = "my_cell.limits:KeepOutBox"

    # cell file
    safety:
      limits:
        - {type: keep_out_box, robot: chisel_arm, min: [0.5, 0.1, 0.0], max: [0.7, 0.3, 0.2]}

The class subclasses :class:`UserLimit`: ``Params`` (a pydantic model of its keys, validated at load with the
file's lines), ``build`` (one instance for a cell), ``rows`` (as every limit), and optionally ``properties``,
the checks of its own that ``dpaftg verify-shield`` runs besides the shield's (docs/safety-testing.md).
"""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel

from dpaftg_ctrl.safety.context import ArmKinematics
from dpaftg_ctrl.safety.limits.base import Limit

if TYPE_CHECKING:
    from dpaftg_ctrl.config.safety import SafetyConfig
    from dpaftg_ctrl.config.user_limits import LimitEntry

__all__ = ["UserLimit", "build_user_limits"]


class UserLimit(Limit):
    """Base of a limit from a user's package. General rows are soft unless the class sets ``soft = False``."""

    Params: ClassVar[type[BaseModel]]
    type_name: str = ""  # the entry point name it was built from (set by build_user_limits)

    @classmethod
    @abc.abstractmethod
    def build(cls, params: Any, arms: Mapping[str, ArmKinematics], safety: SafetyConfig) -> UserLimit:
        """One instance for a cell: ``params`` is a validated ``Params``; ``arms`` by robot name (their
        ``columns`` place the rows in the decision vector)."""

    def properties(self, kit: Any) -> Sequence[Any]:
        """Properties of this limit's own for ``verify-shield`` (``dpaftg_ctrl.safety.testing.Property``
        instances, built for ``kit``, a ``ShieldKit``); none by default."""
        return ()


def build_user_limits(entries: Sequence[LimitEntry], arms: Mapping[str, ArmKinematics],
                      safety: SafetyConfig) -> list[UserLimit]:
    """The cell's ``safety.limits``, each built by its registered class (loaded through the entry points)."""
    from dpaftg_ctrl.registry import limit_class

    out: list[UserLimit] = []
    for entry in entries:
        cls = limit_class(entry.type)
        if not (isinstance(cls, type) and issubclass(cls, UserLimit)):
            raise TypeError(f"limit type '{entry.type}' is {cls!r}, not a UserLimit subclass")
        limit = cls.build(cls.Params.model_validate(entry.params), arms, safety)
        limit.type_name = entry.type
        out.append(limit)
    return out
