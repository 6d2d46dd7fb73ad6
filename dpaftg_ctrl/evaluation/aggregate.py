"""The paper's tables from per-trial result rows (pure functions; rows as ``dpaftg sim`` writes them, plus
``entry``, ``set`` and ``label``).

Aggregation rules (the paper's Table 2 caption), through ``dpaftg_ctrl.metrics.summarize``: Episode Completion
and Task Success over all trials (success = completed and quality >= 2); Mean Execution Quality over all trials
with aborts (and incomplete trials) scored 0; Mean Execution Speed and Mean Peak ||F||max over completed
trials only. An entry without trials (or without completed trials, for speed and force) reads None ("NA").

Statistics (``dpaftg_ctrl.evaluation.stats``): every rate carries its Wilson 95 % interval (fractions), every
mean its sample standard deviation and count over the same trials it averages. The trials are paired across
entries (the same seeds, ``EvalProtocol.seed_of``); ``paired`` compares each entry with the full method on
the trials both ran (discordant pairs and the exact McNemar p-value).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dpaftg_ctrl.evaluation.protocol import EvalProtocol
from dpaftg_ctrl.evaluation.stats import mcnemar_exact, rate, spread
from dpaftg_ctrl.metrics import summarize

__all__ = ["apply_speed_reference", "build_tables", "paired_comparison", "reference_times", "summary_row"]

Row = Mapping[str, Any]
OUTCOMES = ("success", "unsafe_completion", "abort", "incomplete")


def summary_row(rows: Sequence[Row]) -> dict[str, Any]:
    """One line of the method / ablation table: the paper's figures (percent, means), each rate's Wilson 95 %
    interval (fractions) and each mean's standard deviation and count."""
    if not rows:
        return {"trials": 0, "completion_pct": None, "success_pct": None, "mean_quality": None, "mean_speed": None,
                "mean_peak_force_n": None, "completed": 0, "succeeded": 0, "completion_ci": None,
                "success_ci": None, "quality_std": None, "speed_std": None, "speed_n": 0, "peak_force_std_n": None}
    s = summarize(rows)
    done = [r for r in rows if r["completed"]]
    completion, success = rate(r["completed"] for r in rows), rate(r["success"] for r in rows)
    quality = spread(r["quality"] for r in rows)
    speed = spread(r.get("speed") for r in done)
    force = spread(r["peak_force_n"] for r in done)
    return {"trials": s["trials"], "completion_pct": 100.0 * s["completion"], "success_pct": 100.0 * s["success"],
            "mean_quality": s["mean_quality"], "mean_speed": s["mean_speed"],
            "mean_peak_force_n": s["mean_peak_force_n"], "completed": completion["k"], "succeeded": success["k"],
            "completion_ci": completion["ci"], "success_ci": success["ci"], "quality_std": quality["std"],
            "speed_std": speed["std"], "speed_n": speed["n"], "peak_force_std_n": force["std"]}


def reference_times(rows: Sequence[Row], protocol: EvalProtocol) -> dict[str, float]:
    """T_reference per shape: the protocol's figure, else the mean completed time of the reference runs."""
    ref_entries = set(protocol.reference_entries)
    extra = protocol.reference_entry_name()
    if extra is not None:
        ref_entries.add(extra)
    acc: dict[str, list[float]] = {}
    for r in rows:
        if r.get("entry") in ref_entries and r["completed"]:
            acc.setdefault(r["shape"], []).append(float(r["duration_s"]))
    out = {shape: float(np.mean(v)) for shape, v in acc.items()}
    out.update({k: float(v) for k, v in protocol.reference_times.items()})
    for shape in {*protocol.all_shapes(), *protocol.all_shapes(quick=True), *acc}:
        given = protocol.reference_time_of(shape)
        if given is not None:
            out[shape] = given
    return out


def apply_speed_reference(rows: Sequence[Row], refs: Mapping[str, float]) -> list[dict[str, Any]]:
    """Rows with ``speed`` = T_ref(shape) / duration for completed trials, None otherwise or without a reference."""
    out = []
    for r in rows:
        row = dict(r)
        ref = refs.get(row["shape"])
        row["speed"] = (round(ref / row["duration_s"], 4) if row["completed"] and ref is not None
                        and row["duration_s"] > 0 else None)
        out.append(row)
    return out


def _of(rows: Sequence[Row], entry: str, set_name: str, shape: str | None = None) -> list[Row]:
    return [r for r in rows if r.get("entry") == entry and r.get("set") == set_name
            and (shape is None or r["shape"] == shape)]


def _per_trial(rows: Sequence[Row], protocol: EvalProtocol, shapes: Sequence[str]) -> dict[str, Any]:
    ours, rival = protocol.ours_name, protocol.rival_name
    names = [ours] + ([rival] if rival else [])
    by_key = {n: {(r["shape"], r["seed"]): r for r in _of(rows, n, "in_distribution")} for n in names}
    keys = sorted(by_key[ours], key=lambda k: (list(shapes).index(k[0]) if k[0] in shapes else len(shapes), k[1]))
    table_rows = []
    for key in keys:
        line: dict[str, Any] = {"trial": by_key[ours][key].get("label", f"{key[0]}-{key[1]}"), "shape": key[0],
                                "seed": key[1]}
        for side, n in zip(("ours", "rival"), names, strict=False):
            r = by_key[n].get(key)
            line[side] = None if r is None else {"speed": r.get("speed"), "quality": r["quality"],
                                                 "peak_force_n": r["peak_force_n"], "completed": r["completed"]}
        table_rows.append(line)
    means: dict[str, Any] = {}
    for side, n in zip(("ours", "rival"), names, strict=False):
        s = summary_row(_of(rows, n, "in_distribution"))
        means[side] = {"speed": s["mean_speed"], "quality": s["mean_quality"],
                       "peak_force_n": s["mean_peak_force_n"], "speed_std": s["speed_std"],
                       "quality_std": s["quality_std"], "peak_force_std_n": s["peak_force_std_n"]}
    return {"ours": ours, "rival": rival, "rows": table_rows, "mean": means}


def _outcomes(rows: Sequence[Row]) -> dict[str, Any]:
    causes: dict[str, int] = {}
    for r in rows:
        if r["outcome"] == "abort":
            cause = r.get("abort_reason") or "unknown"
            causes[cause] = causes.get(cause, 0) + 1
    return {"trials": len(rows), **{k: sum(r["outcome"] == k for r in rows) for k in OUTCOMES},
            "ci": {k: rate(r["outcome"] == k for r in rows)["ci"] for k in OUTCOMES},
            "abort_causes": dict(sorted(causes.items()))}


def paired_comparison(rows: Sequence[Row], ours: str, other: str, set_name: str) -> dict[str, Any]:
    """Task success of ``ours`` against ``other`` on the trials both ran (same set, shape and seed): the pairs,
    the discordant ones and the exact McNemar p-value."""
    a = {(r["shape"], r["seed"]): bool(r["success"]) for r in _of(rows, ours, set_name)}
    b = {(r["shape"], r["seed"]): bool(r["success"]) for r in _of(rows, other, set_name)}
    keys = sorted(set(a) & set(b), key=lambda k: (str(k[0]), k[1]))
    both = sum(a[k] and b[k] for k in keys)
    only_ours = sum(a[k] and not b[k] for k in keys)
    only_other = sum(b[k] and not a[k] for k in keys)
    return {"ours": ours, "other": other, "set": set_name, "pairs": len(keys), "both": both,
            "ours_only": only_ours, "other_only": only_other, "neither": len(keys) - both - only_ours - only_other,
            "mcnemar_p": mcnemar_exact(only_ours, only_other) if keys else None}


def build_tables(rows: Sequence[Row], protocol: EvalProtocol, *, shapes: Mapping[str, Sequence[str]] | None = None
                 ) -> dict[str, Any]:
    """Every table of the paper's evaluation. ``shapes``: set -> shapes actually run (default: the protocol's)."""
    sets = shapes or {k: v[0] for k, v in protocol.shape_sets().items()}
    in_shapes, zs_shapes = list(sets["in_distribution"]), list(sets["zero_shot"])
    zs_names = list(protocol.zero_shot_entries if protocol.zero_shot_entries is not None else protocol.methods)
    methods = [{"name": n, **summary_row(_of(rows, n, "in_distribution"))} for n in protocol.methods]
    ablations = [{"name": n, **summary_row(_of(rows, n, "in_distribution"))}
                 for n in [protocol.full_name, *protocol.ablations]] if protocol.ablations else []
    gen_rows = []
    for n in zs_names:
        per_shape = {shape: summary_row(_of(rows, n, "zero_shot", shape)) for shape in zs_shapes}
        gen_rows.append({"name": n, "per_shape": per_shape})
    failures = [{"name": n, **_outcomes(_of(rows, n, "zero_shot"))} for n in zs_names]
    in_failures = [{"name": n, **_outcomes(_of(rows, n, "in_distribution"))} for n in protocol.entries]
    full = protocol.full_name
    paired = [paired_comparison(rows, full, n, set_name) for set_name in ("in_distribution", "zero_shot")
              for n in protocol.entries if n != full]
    return {"protocol": protocol.name, "full_method": full,
            "shapes": {"in_distribution": in_shapes, "zero_shot": zs_shapes},
            "method_comparison": methods, "per_trial": _per_trial(rows, protocol, in_shapes),
            "ablations": ablations, "generalization": {"shapes": zs_shapes, "rows": gen_rows},
            "failure_outcomes": failures, "in_distribution_outcomes": in_failures, "paired": paired}
