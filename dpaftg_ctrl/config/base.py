"""Shared pieces of every config model: strict base class, finite floats, poses, validation with lines."""

from __future__ import annotations

import math
import re
import types
import typing
from typing import Annotated, Any, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from dpaftg_ctrl.config.errors import ConfigError, ConfigFault
from dpaftg_ctrl.config.yaml_source import YamlSource

__all__ = ["Pose", "PositiveFloat", "StrictModel", "Vec3", "validate_source"]


class StrictModel(BaseModel):
    """Base of every config model: unknown keys refused, NaN and inf refused, immutable."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _no_booleans_as_numbers(cls, data: Any) -> Any:
        """pydantic reads ``true`` as 1 for an int or float field: a boolean where no boolean belongs is refused
        (YAML 1.1's ``yes``/``on`` never get this far: the loader refuses them)."""
        if isinstance(data, dict):
            for name, value in data.items():
                field = cls.model_fields.get(name) if isinstance(name, str) else None
                if field is not None and _has_bool(value) and not _admits_bool(field.annotation):
                    raise PydanticCustomError("bool_as_number", "a boolean where a number or text belongs "
                                              "(write the value itself)", {"key": name})
        return data


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    return isinstance(value, list | tuple) and any(isinstance(v, bool) for v in value)


def _admits_bool(annotation: Any) -> bool:
    """Whether a field's type accepts a bool as such (bool itself, Any, object, a union or tuple holding it)."""
    if annotation is bool or annotation is Any or annotation is object:
        return True
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _admits_bool(typing.get_args(annotation)[0])
    if origin is typing.Literal:
        return any(isinstance(a, bool) for a in typing.get_args(annotation))
    if origin in (typing.Union, types.UnionType, tuple, list, dict):
        return any(_admits_bool(a) for a in typing.get_args(annotation) if a is not Ellipsis)
    return False


def _positive(v: float) -> float:
    if not v > 0:
        raise ValueError("must be > 0")
    return v


PositiveFloat = Annotated[float, AfterValidator(_positive)]
Vec3 = Annotated[tuple[float, float, float], Field(description="[x, y, z]")]


class Pose(StrictModel):
    """A rigid transform: translation (m) and URDF roll-pitch-yaw (rad, fixed axes x, y, z)."""

    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)

    def matrix(self) -> Any:
        from dpaftg_ctrl.robot_model import pose_matrix

        return pose_matrix(self.xyz, self.rpy)


M = TypeVar("M", bound=BaseModel)


def _data_path(data: Any, loc: tuple[Any, ...]) -> tuple[str | int, ...]:
    """Map a pydantic error location onto the path in the input data.

    Discriminated unions put the tag (the device's ``type``) into the location; it is not a key of the file
    and is dropped. A key missing from the input stays in the path (its line is its parent's).
    """
    out: list[str | int] = []
    cur = data
    for part in loc:
        in_dict = isinstance(cur, dict) and part in cur
        in_list = isinstance(cur, list) and isinstance(part, int) and 0 <= part < len(cur)
        if in_dict or in_list:
            out.append(part)
            cur = cur[part]
        elif isinstance(cur, dict) and cur.get("type") == part:
            continue  # union tag
        elif isinstance(part, str) and isinstance(cur, dict) and not _TYPE_LABEL.search(part):
            out.append(part)  # a missing key
            cur = None
        # else: a union member's label ('constrained-float', 'tuple[...]') below a value: not a key
    return tuple(out)


_TYPE_LABEL = re.compile(r"[\[\-]|^(function|tagged-union)")
_TYPE_MISMATCH = {"float_type", "float_parsing", "int_type", "int_parsing", "tuple_type", "list_type",
                  "string_type", "bool_type", "bool_parsing", "dict_type", "model_type", "none_required"}


def _reason(err: dict[str, Any]) -> str:
    msg = str(err.get("msg", "invalid")).removeprefix("Value error, ").removeprefix("Assertion failed, ")
    if err.get("type") == "extra_forbidden":
        return "unknown key"
    if err.get("type") == "missing":
        return "required key missing"
    if "input" in err and err.get("type") not in ("missing",) and not isinstance(err["input"], dict | list):
        val = err["input"]
        if isinstance(val, float) and math.isnan(val):
            return f"{msg} (got NaN)"
        return f"{msg} (got {val!r})"
    return msg


def validate_source(model: type[M], source: YamlSource, context: dict[str, Any] | None = None) -> M:
    """Validate ``source.data`` into ``model``; every error becomes a ConfigFault with file, line, key path."""
    if not isinstance(source.data, dict):
        raise ConfigError([source.fault((), f"expected a mapping at the top level, got "
                                             f"{type(source.data).__name__}")])
    try:
        return model.model_validate(source.data, context=context)
    except ValidationError as exc:
        faults: list[ConfigFault] = []
        errors = exc.errors()
        paths = [_data_path(source.data, tuple(e["loc"])) for e in errors]
        for err, path in zip(errors, paths, strict=True):
            # a union's members each report: drop "not a tuple" beside "above the bound" of the same value
            if err.get("type") in _TYPE_MISMATCH and sum(p == path for p in paths) > 1 and any(
                    p == path and e.get("type") not in _TYPE_MISMATCH for p, e in zip(paths, errors, strict=True)):
                continue
            loc = tuple(err["loc"])
            if err.get("type") == "bool_as_number":  # raised by the model for one of its keys: name that key
                loc = (*loc, err["ctx"]["key"])
            faults.append(source.fault(_data_path(source.data, loc), _reason(err)))
        raise ConfigError(faults) from None
