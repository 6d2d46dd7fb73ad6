"""``safety.limits``: limits of an integrator's own, each named by the type its package registered.

A cell file lists them as mappings, ``{type: keep_out_box, robot: chisel_arm, ...}``. The type is looked up
among the entry points of ``dpaftg.limits`` and the other keys are validated by that class's ``Params`` model,
at load, with the file, line and key of every fault: a limit the filter could not build is refused before
anything moves, like any other setting.
"""

from __future__ import annotations

from typing import Any

from pydantic import ConfigDict, Field, ValidationError

from dpaftg_ctrl.config.base import StrictModel, _reason
from dpaftg_ctrl.config.errors import ConfigFault
from dpaftg_ctrl.config.yaml_source import YamlSource

__all__ = ["LimitEntry", "user_limit_faults"]


class LimitEntry(StrictModel):
    """One user limit: its registered ``type``; every other key belongs to the limit's ``Params``."""

    model_config = ConfigDict(extra="allow")

    type: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_\-]*$", description="entry point name in 'dpaftg.limits'")

    @property
    def params(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


def user_limit_faults(entries: tuple[LimitEntry, ...], robots: set[str], src: YamlSource) -> list[ConfigFault]:
    """Unknown types, parameters the limit's ``Params`` refuses, and robots that are not in the cell."""
    from dpaftg_ctrl.registry import limit_class

    faults: list[ConfigFault] = []
    for i, entry in enumerate(entries):
        base = ("safety", "limits", i)
        try:
            cls = limit_class(entry.type)
        except KeyError as exc:
            faults.append(src.fault((*base, "type"), str(exc.args[0])))
            continue
        except Exception as exc:  # a broken plug-in is a fault of this file, not a traceback
            faults.append(src.fault((*base, "type"), f"cannot load limit type '{entry.type}': {exc!r}"))
            continue
        try:
            params = cls.Params.model_validate(entry.params)
        except ValidationError as exc:
            for err in exc.errors():
                loc = tuple(p for p in err["loc"] if isinstance(p, str | int))
                faults.append(src.fault((*base, *loc), _reason(err)))
            continue
        robot = getattr(params, "robot", None)
        if robot is not None and robot not in robots:
            faults.append(src.fault((*base, "robot"), f"no robot named '{robot}' (robots: {sorted(robots)})"))
    return faults
