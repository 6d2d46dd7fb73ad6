"""``results.json``: the report's one machine-readable summary, in the form issue 11 fixes.

    {"methods": {NAME: {"in_distribution": BLOCK, "hexagon": BLOCK, "triangle": BLOCK}}, "meta": {...}}

with BLOCK = {"completion", "success", "success_ci": [lo, hi], "quality", "speed", "peak_force_n", "trials",
...}: rates as fractions in [0, 1] with their Wilson 95 % intervals, means with their standard deviations.
NAME is the protocol's entry name (every method and ablation; the full method is "DPA-FTG" in
``configs/eval/paper.yaml``); each zero-shot shape has its own block, keyed by the shape's name. A block of a
set an entry did not run reads ``trials: 0`` and None for every figure. The per-trial rows are in
``trials.json`` beside it.

:func:`validate_results` checks a document against this form (the test of the schema, and ``dpaftg report``
before it writes).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["BLOCK_KEYS", "REQUIRED_KEYS", "build_results", "validate_results"]

REQUIRED_KEYS = ("completion", "success", "success_ci", "quality", "speed", "peak_force_n", "trials")
# what a block holds beyond the keys (spreads, counts, the completion interval)
BLOCK_KEYS = (*REQUIRED_KEYS, "completion_ci", "completed", "succeeded", "quality_std", "speed_std", "speed_n",
              "peak_force_std_n")


def _block(summary: Mapping[str, Any]) -> dict[str, Any]:
    """A results block from an aggregate summary row (percent -> fractions)."""
    def frac(pct: float | None) -> float | None:
        return None if pct is None else round(pct / 100.0, 6)

    def rnd(v: float | None, digits: int = 4) -> float | None:
        return None if v is None else round(float(v), digits)

    def ci(v: Any) -> list[float] | None:
        return None if v is None else [round(float(v[0]), 6), round(float(v[1]), 6)]

    return {"completion": frac(summary["completion_pct"]), "success": frac(summary["success_pct"]),
            "success_ci": ci(summary["success_ci"]), "quality": rnd(summary["mean_quality"]),
            "speed": rnd(summary["mean_speed"]), "peak_force_n": rnd(summary["mean_peak_force_n"], 3),
            "trials": int(summary["trials"]), "completion_ci": ci(summary["completion_ci"]),
            "completed": int(summary["completed"]), "succeeded": int(summary["succeeded"]),
            "quality_std": rnd(summary["quality_std"]), "speed_std": rnd(summary["speed_std"]),
            "speed_n": int(summary["speed_n"]), "peak_force_std_n": rnd(summary["peak_force_std_n"], 3)}


def shape_key(shape: str) -> str:
    """A zero-shot shape's key: its name (a workpiece file by its stem)."""
    return Path(shape).stem


def build_results(tables: Mapping[str, Any], meta: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """results.json from the aggregate tables (``aggregate.build_tables``)."""
    from dpaftg_ctrl.evaluation.aggregate import summary_row

    empty = summary_row([])
    in_dist = {r["name"]: r for r in [*tables["method_comparison"], *tables["ablations"]]}
    zero_shot = {r["name"]: r["per_shape"] for r in tables["generalization"]["rows"]}
    names = list(dict.fromkeys([*in_dist, *zero_shot]))
    methods: dict[str, Any] = {}
    for name in names:
        entry = {"in_distribution": _block(in_dist.get(name, empty))}
        for shape in tables["generalization"]["shapes"]:
            entry[shape_key(shape)] = _block(zero_shot.get(name, {}).get(shape, empty))
        methods[name] = entry
    out: dict[str, Any] = {"methods": methods}
    if meta is not None:
        out["meta"] = dict(meta)
    return out


def _is_fraction(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0.0 <= v <= 1.0


def validate_results(doc: Any, *, shapes: tuple[str, ...] = ("hexagon", "triangle"),
                     full_method: str = "DPA-FTG") -> list[str]:
    """Every way ``doc`` departs from the results.json form (empty: it conforms)."""
    faults: list[str] = []
    if not isinstance(doc, dict) or not isinstance(doc.get("methods"), dict):
        return ["top level: expected an object with a 'methods' object"]
    methods = doc["methods"]
    if full_method not in methods:
        faults.append(f"methods: no entry '{full_method}' (the full method's name)")
    for name, entry in methods.items():
        if not isinstance(entry, dict):
            faults.append(f"methods.{name}: expected an object")
            continue
        for set_name in ("in_distribution", *shapes):
            where = f"methods.{name}.{set_name}"
            block = entry.get(set_name)
            if not isinstance(block, dict):
                faults.append(f"{where}: missing")
                continue
            missing = [k for k in REQUIRED_KEYS if k not in block]
            if missing:
                faults.append(f"{where}: missing {missing}")
                continue
            n = block["trials"]
            if not isinstance(n, int) or isinstance(n, bool) or n < 0:
                faults.append(f"{where}.trials: expected a count, got {n!r}")
                continue
            for key in ("completion", "success"):
                v = block[key]
                if n == 0 and v is None:
                    continue
                if not _is_fraction(v):
                    faults.append(f"{where}.{key}: expected a fraction in [0, 1], got {v!r}")
            ci = block["success_ci"]
            if n == 0 and ci is None:
                pass
            elif not (isinstance(ci, list) and len(ci) == 2 and all(_is_fraction(x) for x in ci)
                      and ci[0] <= ci[1]):
                faults.append(f"{where}.success_ci: expected [lo, hi] fractions with lo <= hi, got {ci!r}")
            elif _is_fraction(block["success"]) and not ci[0] - 1e-9 <= block["success"] <= ci[1] + 1e-9:
                faults.append(f"{where}.success_ci: {ci} does not hold the rate {block['success']}")
            if _is_fraction(block["success"]) and _is_fraction(block["completion"]) \
                    and block["success"] > block["completion"] + 1e-9:
                faults.append(f"{where}: success {block['success']} above completion {block['completion']}")
            q = block["quality"]
            if q is not None and not (isinstance(q, (int, float)) and 0.0 <= q <= 3.0):
                faults.append(f"{where}.quality: expected a mean in [0, 3], got {q!r}")
            for key in ("speed", "peak_force_n"):
                v = block[key]
                if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                    faults.append(f"{where}.{key}: expected a non-negative number or null, got {v!r}")
    return faults
