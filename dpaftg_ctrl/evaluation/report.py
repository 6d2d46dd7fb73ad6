"""``tables.md``: the paper's Tables 1-5 with our simulated numbers and their intervals beside the paper's, then
the paired comparisons and the checks of agreement with the paper (``agreement``).

Cell notation: a rate is ``percent [lo, hi]``, its Wilson 95 % interval in percent; a mean is ``mean ± std``
(sample standard deviation) with ``(n N)`` where it is averaged over fewer trials than the row has (speed and
peak force: completed trials only); the paper's figure sits in the column after ours.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from dpaftg_ctrl.evaluation import paper_tables as paper

__all__ = ["fmt", "fmt_mean", "fmt_rate", "render_markdown"]


def fmt(value: Any, digits: int = 2) -> str:
    """A table cell: NA for a missing figure."""
    if value is None:
        return "NA"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    return f"{float(value):.{digits}f}"


def fmt_rate(pct: float | None, ci: Sequence[float] | None) -> str:
    """``66.7 [41.7, 84.8]``: a rate in percent with its Wilson interval (fractions in, percent out)."""
    if pct is None or ci is None:
        return "NA"
    return f"{pct:.1f} [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def fmt_mean(mean: float | None, std: float | None, n: int | None = None, trials: int | None = None,
             digits: int = 2) -> str:
    """``2.73 ± 0.46``, with ``(n 12)`` when the mean is over fewer values than the row's trials."""
    if mean is None:
        return "NA"
    text = f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None else "")
    if n is not None and trials is not None and n != trials:
        text += f" (n {n})"
    return text


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":-:"] * (len(header) - 1)) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def _summary_lines(rows: Sequence[Mapping[str, Any]], first: str, ref: Mapping[str, Any]) -> list[str]:
    header = [first, "Trials", "Episode Comp. (%)", "paper", "Task Success (%)", "paper",
              "Mean Exec. Quality (0-3)", "paper", "Mean Exec. Speed (x ref.)", "paper",
              "Mean Peak ‖F‖max (N)", "paper"]
    out = []
    for r in rows:
        p = ref.get(r["name"], (None,) * 5)
        out.append([r["name"], fmt(r["trials"]), fmt_rate(r["completion_pct"], r["completion_ci"]), fmt(p[0], 1),
                    fmt_rate(r["success_pct"], r["success_ci"]), fmt(p[1], 1),
                    fmt_mean(r["mean_quality"], r["quality_std"]), fmt(p[2]),
                    fmt_mean(r["mean_speed"], r["speed_std"], r["speed_n"], r["trials"]), fmt(p[3]),
                    fmt_mean(r["mean_peak_force_n"], r["peak_force_std_n"], r["completed"], r["trials"], 1),
                    fmt(p[4], 1)])
    return _table(header, out)


def _paper_trial(name: str | None, label: str) -> str:
    v = paper.TABLE1.get(name or "", {}).get(label)
    return "-" if v is None else f"{v[0]:.2f} / {v[1]} / {v[2]:.0f}"


def _per_trial_lines(pt: Mapping[str, Any]) -> list[str]:
    sides = [s for s in ("ours", "rival") if pt.get(s)]
    header = ["Trial"] + [f"{pt[s]} {col}" for s in sides
                          for col in ("Exec. Speed", "Exec. Qual.", "Peak ‖F‖max (N)")]
    header += [f"paper {pt[s]} (speed / qual. / ‖F‖max)" for s in sides]
    rows = []
    for line in pt["rows"]:
        cells = [line["trial"]]
        for s in sides:
            v = line.get(s)
            cells += (["-"] * 3 if v is None else [fmt(v["speed"]), fmt(v["quality"]), fmt(v["peak_force_n"], 1)])
        cells += [_paper_trial(pt[s], line["trial"]) for s in sides]
        rows.append(cells)
    mean = ["**Mean ± std**"]
    for s in sides:
        m = pt["mean"][s]
        mean += [fmt_mean(m["speed"], m["speed_std"]), fmt_mean(m["quality"], m["quality_std"]),
                 fmt_mean(m["peak_force_n"], m["peak_force_std_n"], digits=1)]
    for s in sides:
        pm = paper.TABLE1_MEAN.get(pt[s])
        mean.append("-" if pm is None else f"{pm[0]:.2f} / {pm[1]:.2f} / {pm[2]:.1f}")
    return _table(header, [*rows, mean])


def _generalization_lines(gen: Mapping[str, Any]) -> list[str]:
    header = ["Method"]
    for shape in gen["shapes"]:
        header += [f"{shape} Trials", f"{shape} Episode Comp. (%)", "paper", f"{shape} Task Success (%)", "paper",
                   f"{shape} Mean Exec. Qual.", "paper"]
    rows = []
    for r in gen["rows"]:
        cells = [r["name"]]
        for shape in gen["shapes"]:
            s = r["per_shape"][shape]
            p = paper.TABLE4.get(r["name"], {}).get(shape, (None, None, None))
            cells += [fmt(s["trials"]), fmt_rate(s["completion_pct"], s["completion_ci"]), fmt(p[0], 0),
                      fmt_rate(s["success_pct"], s["success_ci"]), fmt(p[1], 0),
                      fmt_mean(s["mean_quality"], s["quality_std"]), fmt(p[2])]
        rows.append(cells)
    return _table(header, rows)


def _count(r: Mapping[str, Any], key: str) -> str:
    n = r["trials"]
    ci = r.get("ci", {}).get(key)
    return f"{r[key]}/{n}" + (f" [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]%" if ci is not None else "")


def _outcome_lines(rows: Sequence[Mapping[str, Any]], with_paper: bool) -> list[str]:
    header = ["Method", "Success"] + (["paper"] if with_paper else []) + ["Unsafe Completion"] \
        + (["paper"] if with_paper else []) + ["Abort"] + (["paper"] if with_paper else []) \
        + ["Incomplete (timeout)", "Abort causes"]
    out = []
    for r in rows:
        p = paper.TABLE5.get(r["name"])
        causes = ", ".join(f"{k} {v}" for k, v in r["abort_causes"].items()) or "-"
        cells = [r["name"]]
        for i, key in enumerate(("success", "unsafe_completion", "abort")):
            cells.append(_count(r, key))
            if with_paper:
                cells.append("NA" if p is None else f"{p[i]}/10")
        cells += [_count(r, "incomplete"), causes]
        out.append(cells)
    return _table(header, out)


def _paired_lines(paired: Sequence[Mapping[str, Any]]) -> list[str]:
    header = ["Set", "Full method vs", "Paired trials", "both succeed", "only full", "only other", "neither",
              "exact McNemar p"]
    rows = [[p["set"], p["other"], fmt(p["pairs"]), fmt(p["both"]), fmt(p["ours_only"]), fmt(p["other_only"]),
             fmt(p["neither"]), fmt(p["mcnemar_p"], 3)] for p in paired if p["pairs"]]
    return _table(header, rows) if rows else ["(no paired trials)"]


def _agreement_lines(agr: Mapping[str, Any]) -> list[str]:
    lines = ["Task Success orderings of the paper, by our intervals:", ""]
    lines += _table(["Paper's claim", "ours (%)", "verdict"],
                    [[f"{o['better']} > {o['worse']}",
                      f"{fmt(o.get('better_pct'), 1)} vs {fmt(o.get('worse_pct'), 1)}", o["verdict"]]
                     for o in agr["orderings"]]
                    + [[f"{agr['bc']['name']} {agr['bc']['claim']}", fmt(agr["bc"].get("success_pct"), 1),
                        agr["bc"]["verdict"]]])
    off = [c for c in agr["rates"] if c["verdict"] in ("below paper", "above paper")]
    lines += ["", f"Rates where the paper's figure lies outside our Wilson 95 % interval ({len(off)} of "
              f"{len(agr['rates'])} checked):", ""]
    if off:
        lines += _table(["Entry", "Set", "Rate", "ours (%) [95 % CI]", "paper (%)", "verdict"],
                        [[c["name"], c["set"], c["rate"],
                          f"{c['ours_pct']:.1f} [{c['ci_pct'][0]:.1f}, {c['ci_pct'][1]:.1f}]",
                          fmt(c["paper_pct"], 1), c["verdict"]] for c in off])
    else:
        lines.append("(none)")
    return lines


def render_markdown(tables: Mapping[str, Any], *, refs: Mapping[str, float], cell: str, quick: bool,
                    notes: str | None = None) -> str:
    sh = tables["shapes"]
    lines = [f"# Evaluation '{tables['protocol']}'{' (quick smoke run)' if quick else ''}", "",
             f"Simulated cell `{cell}`; in-distribution shapes {', '.join(sh['in_distribution'])}; zero-shot shapes "
             f"{', '.join(sh['zero_shot'])}. The paper's columns are its real-hardware "
             f"results ({paper.TRIALS['in_distribution']} trials in distribution, "
             f"{paper.TRIALS['per_unseen_shape']} per unseen shape; `dpaftg_ctrl/evaluation/paper_tables.py`).",
             "",
             "Execution Speed = T_ref / T_trial with T_ref per shape: "
             + (", ".join(f"{k} {v:.2f} s" for k, v in sorted(refs.items())) or "none (speed NA)")
             + " (the scripted expert stands in for the paper's human). Mean Execution Quality counts aborts and "
             "timeouts as 0; Execution Speed and Peak Force are averaged over completed trials only; Task Success "
             "= completed and quality >= 2.",
             "",
             "Statistics: a rate reads `percent [lo, hi]`, its Wilson 95 % score interval; a mean reads "
             "`mean ± std` (sample standard deviation), with `(n N)` where fewer trials than the row's enter it. "
             "Every entry runs the same seeds (trial i on a shape has the same draw of bond strengths and pose for "
             "every entry), so the comparisons are paired.", ""]
    pt = tables["per_trial"]
    lines += [f"## Table 1: per-trial results, {pt['ours']}" + (f" vs {pt['rival']}" if pt.get("rival") else ""),
              ""]
    lines += _per_trial_lines(pt)
    lines += ["", "## Table 2: overall in-distribution performance (method comparison)", ""]
    lines += _summary_lines(tables["method_comparison"], "Method", paper.TABLE2)
    if tables["ablations"]:
        lines += ["", "## Table 3: ablations (in distribution)", ""]
        lines += _summary_lines(tables["ablations"], "Variant", paper.TABLE3)
    lines += ["", "## Table 4: zero-shot generalization to unseen geometries", ""]
    lines += _generalization_lines(tables["generalization"])
    lines += ["", "## Table 5: outcome decomposition on the zero-shot set", ""]
    lines += _outcome_lines(tables["failure_outcomes"], with_paper=True)
    lines += ["", "## Outcome decomposition in distribution (every entry)", ""]
    lines += _outcome_lines(tables["in_distribution_outcomes"], with_paper=False)
    if tables.get("paired"):
        lines += ["", f"## Paired comparison of Task Success with {tables.get('full_method', pt['ours'])} "
                  "(the trials both ran, same seeds)", ""]
        lines += _paired_lines(tables["paired"])
    if tables.get("agreement"):
        lines += ["", "## Agreement with the paper", ""]
        lines += _agreement_lines(tables["agreement"])
    lines += ["", "## Where and why the simulation differs from the paper's hardware results", ""]
    lines.append(notes.strip() if notes else "(no notes given: `dpaftg report --notes FILE` adds them here)")
    return "\n".join(lines) + "\n"
