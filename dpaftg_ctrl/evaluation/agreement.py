"""Where our simulated results agree with the paper's hardware results, by interval, not by eye.

Two kinds of check, both computed from the aggregate tables (``aggregate.build_tables``) and the paper's
numbers (``paper_tables``):

- a rate check per rate of Tables 2-4 where the paper gives one: is the paper's figure inside our Wilson 95 %
  interval? (A paper figure outside it is a disagreement the trials can see; inside it, they cannot tell.)
- the paper's orderings of Task Success (DPA-FTG > RDP > DP w/ Force > DP-Vanilla, every ablation below the
  full method, BC unsafe): "reproduced" when our intervals separate in the paper's direction, "same direction"
  when the point estimates order as the paper's but the intervals overlap, "reversed" when the point estimates
  order the other way, "missing" without trials.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

from dpaftg_ctrl.evaluation import paper_tables as paper

__all__ = ["compare_with_paper"]

SUCCESS_ORDER = ("DPA-FTG", "RDP", "DP w/ Force", "DP-Vanilla")


def _rate_check(name: str, where: str, what: str, row: Mapping[str, Any], *, keys: tuple[str, str],
                paper_pct: float | None) -> dict[str, Any] | None:
    """``row``: an aggregate summary row; ``keys``: its count and interval keys of the rate."""
    if paper_pct is None:
        return None
    n, ci = row["trials"], row[keys[1]]
    check: dict[str, Any] = {"name": name, "set": where, "rate": what, "paper_pct": paper_pct, "trials": n,
                             "ours_pct": (100.0 * row[keys[0]] / n) if n else None,
                             "ci_pct": [100.0 * ci[0], 100.0 * ci[1]] if ci is not None else None}
    if ci is None:
        check["verdict"] = "missing"
    else:
        inside = 100.0 * ci[0] - 1e-6 <= paper_pct <= 100.0 * ci[1] + 1e-6
        check["verdict"] = "consistent" if inside else ("below paper" if 100.0 * ci[1] < paper_pct
                                                        else "above paper")
    return check


def _order(better: Mapping[str, Any] | None, worse: Mapping[str, Any] | None, names: tuple[str, str]
           ) -> dict[str, Any]:
    out: dict[str, Any] = {"better": names[0], "worse": names[1]}
    if not better or not worse or not better.get("trials") or not worse.get("trials"):
        out["verdict"] = "missing"
        return out
    a, b = better["success_ci"], worse["success_ci"]
    pa, pb = better["success_pct"], worse["success_pct"]
    out.update(better_pct=pa, worse_pct=pb)
    if a[0] > b[1]:
        out["verdict"] = "reproduced"
    elif pa > pb:
        out["verdict"] = "same direction (intervals overlap)"
    elif pa == pb:
        out["verdict"] = "tied"
    else:
        out["verdict"] = "reversed" + ("" if b[0] > a[1] else " (intervals overlap)")
    return out


def compare_with_paper(tables: Mapping[str, Any]) -> dict[str, Any]:
    """The rate checks and ordering checks of the tables against the paper's (see the module docstring)."""
    methods = {r["name"]: r for r in tables["method_comparison"]}
    ablations = {r["name"]: r for r in tables["ablations"]}
    rates: list[dict[str, Any]] = []
    for source, rows in ((paper.TABLE2, methods), (paper.TABLE3, ablations)):
        for name, ref in source.items():
            if name not in rows or (source is paper.TABLE3 and name in methods):  # the full method: once
                continue
            r = rows[name]
            for what, k_key, ci_key, pct in (("Episode Completion", "completed", "completion_ci", ref[0]),
                                             ("Task Success", "succeeded", "success_ci", ref[1])):
                c = _rate_check(name, "in_distribution", what, r, keys=(k_key, ci_key), paper_pct=pct)
                if c is not None:
                    rates.append(c)
    for gen in tables["generalization"]["rows"]:
        for shape, s in gen["per_shape"].items():
            ref4 = paper.TABLE4.get(gen["name"], {}).get(shape)
            if ref4 is None:
                continue
            for what, k_key, ci_key, pct in (("Episode Completion", "completed", "completion_ci", ref4[0]),
                                             ("Task Success", "succeeded", "success_ci", ref4[1])):
                c = _rate_check(gen["name"], shape, what, s, keys=(k_key, ci_key), paper_pct=pct)
                if c is not None:
                    rates.append(c)
    orders = [_order(methods.get(a), methods.get(b), (a, b)) for a, b in itertools.pairwise(SUCCESS_ORDER)]
    full = tables["ablations"][0]["name"] if tables["ablations"] else "DPA-FTG"
    orders += [_order(ablations.get(full), ablations.get(n), (full, n)) for n in ablations if n != full]
    bc = methods.get("BC")
    bc_check: dict[str, Any] = {"name": "BC", "claim": "unsafe (no safe completion)"}
    if not bc or not bc["trials"]:
        bc_check["verdict"] = "missing"
    else:
        bc_check.update(success_pct=bc["success_pct"], trials=bc["trials"])
        bc_check["verdict"] = "reproduced" if bc["succeeded"] == 0 else "not reproduced"
    return {"rates": rates, "orderings": orders, "bc": bc_check,
            "disagreements": sum(c["verdict"] in ("below paper", "above paper") for c in rates)}
