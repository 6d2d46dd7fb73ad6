"""The tables as Markdown (``tables.md``) and the bar charts (``success.png``, ``peak_force.png``)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["fmt", "plot_bars", "render_markdown"]


def fmt(value: Any, digits: int = 2) -> str:
    """A table cell: NA for a missing figure."""
    if value is None:
        return "NA"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    return f"{float(value):.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":-:"] * (len(header) - 1)) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def _summary_lines(rows: list[Mapping[str, Any]], first: str) -> list[str]:
    header = [first, "Trials", "Episode Comp. Rate (%)", "Task Success Rate (%)", "Mean Exec. Quality (0-3)",
              "Mean Exec. Speed (x ref.)", "Mean Peak ‖F‖max (N)"]
    return _table(header, [[r["name"], fmt(r["trials"]), fmt(r["completion_pct"], 1), fmt(r["success_pct"], 1),
                            fmt(r["mean_quality"]), fmt(r["mean_speed"]), fmt(r["mean_peak_force_n"], 1)]
                           for r in rows])


def _per_trial_lines(pt: Mapping[str, Any]) -> list[str]:
    sides = [s for s in ("ours", "rival") if pt.get(s)]
    header = ["Trial"] + [f"{pt[s]} {col}" for s in sides
                          for col in ("Exec. Speed", "Exec. Qual.", "Peak ‖F‖max (N)")]
    rows = []
    for line in pt["rows"]:
        cells = [line["trial"]]
        for s in sides:
            v = line.get(s)
            cells += (["-"] * 3 if v is None else [fmt(v["speed"]), fmt(v["quality"]), fmt(v["peak_force_n"], 1)])
        rows.append(cells)
    mean = ["**Mean**"]
    for s in sides:
        m = pt["mean"][s]
        mean += [fmt(m["speed"]), fmt(m["quality"]), fmt(m["peak_force_n"], 1)]
    return _table(header, [*rows, mean])


def _generalization_lines(gen: Mapping[str, Any]) -> list[str]:
    header = ["Method"] + [f"{shape} {col}" for shape in gen["shapes"]
                           for col in ("Episode Comp. (%)", "Task Success (%)", "Mean Exec. Qual.")]
    rows = []
    for r in gen["rows"]:
        cells = [r["name"]]
        for shape in gen["shapes"]:
            s = r["per_shape"][shape]
            cells += [fmt(s["completion_pct"], 1), fmt(s["success_pct"], 1), fmt(s["mean_quality"])]
        rows.append(cells)
    return _table(header, rows)


def _outcome_lines(rows: list[Mapping[str, Any]]) -> list[str]:
    header = ["Method", "Success", "Unsafe Completion", "Abort", "Incomplete (timeout)", "Abort causes"]
    out = []
    for r in rows:
        n = r["trials"]
        causes = ", ".join(f"{k} {v}" for k, v in r["abort_causes"].items()) or "-"
        out.append([r["name"]] + [f"{r[k]}/{n}" for k in ("success", "unsafe_completion", "abort", "incomplete")]
                   + [causes])
    return _table(header, out)


def render_markdown(tables: Mapping[str, Any], *, refs: Mapping[str, float], cell: str, quick: bool) -> str:
    sh = tables["shapes"]
    lines = [f"# Evaluation '{tables['protocol']}'{' (quick smoke run)' if quick else ''}", "",
             f"Cell `{cell}`; in-distribution shapes {', '.join(sh['in_distribution'])}; zero-shot shapes "
             f"{', '.join(sh['zero_shot'])}. Execution Speed = T_ref / T_trial with T_ref per shape: "
             + (", ".join(f"{k} {v:.2f} s" for k, v in sorted(refs.items())) or "none (speed NA)") + ".",
             "Mean Execution Quality counts aborts and timeouts as 0; Execution Speed and Peak Force are averaged "
             "over completed trials only; Task Success = completed and quality >= 2.", "",
             "## Overall in-distribution performance (method comparison)", ""]
    lines += _summary_lines(tables["method_comparison"], "Method")
    pt = tables["per_trial"]
    lines += ["", f"## Per-trial results, {pt['ours']}" + (f" vs {pt['rival']}" if pt.get("rival") else ""), ""]
    lines += _per_trial_lines(pt)
    if tables["ablations"]:
        lines += ["", "## Ablations (in-distribution)", ""]
        lines += _summary_lines(tables["ablations"], "Variant")
    lines += ["", "## Zero-shot generalization to unseen geometries", ""]
    lines += _generalization_lines(tables["generalization"])
    lines += ["", "## Outcome decomposition on the zero-shot set", ""]
    lines += _outcome_lines(tables["failure_outcomes"])
    lines += ["", "## Outcome decomposition in distribution (every entry)", ""]
    lines += _outcome_lines(tables["in_distribution_outcomes"])
    return "\n".join(lines) + "\n"


def plot_bars(tables: Mapping[str, Any], out: Path, *, excellent_force: float, unsafe_force: float) -> list[Path]:
    """Bar charts per method (in distribution): Task Success and Episode Completion; Mean Peak ||F||max."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = list(tables["method_comparison"]) + [r for r in tables["ablations"][1:]]
    names = [r["name"] for r in rows]
    x = np.arange(len(names))

    def val(r: Mapping[str, Any], k: str) -> float:
        return float("nan") if r[k] is None else float(r[k])

    paths = []
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(names) + 2), 3.6), dpi=120)
    ax.bar(x - 0.2, [val(r, "completion_pct") for r in rows], 0.4, label="Episode Completion", color="#9ecae1")
    ax.bar(x + 0.2, [val(r, "success_pct") for r in rows], 0.4, label="Task Success", color="#3182bd")
    ax.set_ylabel("% of trials")
    ax.set_ylim(0, 105)
    ax.set_xticks(x, names, rotation=20, ha="right", fontsize=8)
    ax.legend(fontsize=8)
    ax.set_title("In-distribution completion and success")
    fig.tight_layout()
    paths.append(out / "success.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(names) + 2), 3.6), dpi=120)
    ax.bar(x, [val(r, "mean_peak_force_n") for r in rows], 0.6, color="#e6550d")
    ax.axhline(excellent_force, color="#31a354", ls="--", lw=1, label=f"{excellent_force:g} N (quality 3 below)")
    ax.axhline(unsafe_force, color="#de2d26", ls="--", lw=1, label=f"{unsafe_force:g} N (unsafe at or above)")
    ax.set_ylabel("mean peak ||F||max (N), completed trials")
    ax.set_xticks(x, names, rotation=20, ha="right", fontsize=8)
    ax.legend(fontsize=8)
    ax.set_title("In-distribution peak chisel force")
    fig.tight_layout()
    paths.append(out / "peak_force.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    return paths
