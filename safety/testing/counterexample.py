"""Counterexample files: one failing case with everything needed to replay it alone.

A file holds the property's name, the violated limit, the failure in words, the seed and case index, the cell
file's text (so that a later edit of the file does not change the replay) and the case itself: arrays, states
and wrenches exactly as the filter saw them (floats round-trip exactly through JSON; NaN and inf are written
as ``NaN`` / ``Infinity``, which Python's json reads back). ``dpaftg verify-shield --replay FILE`` runs it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.safety.filter import FilterState
from dpaftg_ctrl.types import Wrench

__all__ = ["FORMAT", "Counterexample", "decode", "encode", "make_wrench", "read_counterexample",
           "write_counterexample"]

FORMAT = "dpaftg-shield-counterexample/1"


def make_wrench(stamp: Any, force: Any, torque: Any) -> Wrench:
    """A Wrench holding exactly these values, even non-finite ones (a corrupt sample past validation)."""
    w = Wrench(0.0, np.zeros(3), np.zeros(3))
    object.__setattr__(w, "stamp", stamp)
    object.__setattr__(w, "force", np.asarray(force, dtype=np.float64))
    object.__setattr__(w, "torque", np.asarray(torque, dtype=np.float64))
    return w


def encode(value: Any) -> Any:
    """JSON-ready form of a case: arrays, FilterStates and Wrenches tagged so that ``decode`` rebuilds them."""
    if isinstance(value, np.ndarray):
        return {"__array__": value.tolist()}
    if isinstance(value, FilterState):
        return {"__state__": {"stamp": encode(value.stamp), "q": encode(value.q), "qd_prev": encode(value.qd_prev),
                              "wrenches": encode(value.wrenches)}}
    if isinstance(value, Wrench):
        return {"__wrench__": {"stamp": encode(value.stamp), "force": encode(value.force),
                               "torque": encode(value.torque)}}
    if isinstance(value, dict):
        return {str(k): encode(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [encode(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def decode(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {"__array__"}:
            return np.array(value["__array__"], dtype=np.float64)
        if set(value) == {"__state__"}:
            s = value["__state__"]
            return FilterState(decode(s["stamp"]), decode(s["q"]), decode(s["qd_prev"]), decode(s["wrenches"]))
        if set(value) == {"__wrench__"}:
            w = value["__wrench__"]
            return make_wrench(decode(w["stamp"]), decode(w["force"]), decode(w["torque"]))
        return {k: decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [decode(v) for v in value]
    return value


@dataclass(frozen=True)
class Counterexample:
    property: str
    limit: str
    message: str
    seed: int
    index: int
    cell_path: str
    cell_text: str | None
    case: dict[str, Any]


def write_counterexample(path: Path, ce: Counterexample) -> Path:
    data = {"format": FORMAT, "property": ce.property, "limit": ce.limit, "message": ce.message, "seed": ce.seed,
            "index": ce.index, "cell": {"path": ce.cell_path, "text": ce.cell_text}, "case": encode(ce.case),
            "replay": f"dpaftg verify-shield --replay {path}"}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    return path


def read_counterexample(path: str | Path) -> Counterexample:
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    if data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a shield counterexample (format {data.get('format')!r}, expected {FORMAT})")
    return Counterexample(data["property"], data["limit"], data["message"], int(data["seed"]), int(data["index"]),
                          data["cell"]["path"], data["cell"]["text"], decode(data["case"]))
