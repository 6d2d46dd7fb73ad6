"""The report's bar charts: ``success.png`` (completion and success per entry, in distribution, with Wilson
95 % intervals), ``zero_shot.png`` (success per unseen shape, with intervals) and ``peak_force.png`` (mean peak
force ± std with the 30 N and 40 N lines)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["plot_bars"]


def _save(fig: Any, ax: Any, title: str, path: Path) -> Path:
    """Legend, title, layout, file, and the figure closed: how every plot here ends."""
    import matplotlib.pyplot as plt

    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _val(r: Mapping[str, Any], k: str) -> float:
    return float("nan") if r.get(k) is None else float(r[k])


def _ci_err(rows: Sequence[Mapping[str, Any]], pct_key: str, ci_key: str) -> list[list[float]]:
    """Matplotlib's asymmetric error bars (below, above) in percent; 0 where there is no interval."""
    lo, hi = [], []
    for r in rows:
        ci, pct = r.get(ci_key), r.get(pct_key)
        if ci is None or pct is None:
            lo.append(0.0)
            hi.append(0.0)
        else:
            lo.append(max(0.0, pct - 100 * ci[0]))
            hi.append(max(0.0, 100 * ci[1] - pct))
    return [lo, hi]


def plot_bars(tables: Mapping[str, Any], out: Path, *, excellent_force: float, unsafe_force: float) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = list(tables["method_comparison"]) + [r for r in tables["ablations"][1:]]
    names = [r["name"] for r in rows]
    x = np.arange(len(names))
    width = max(5.0, 1.1 * len(names) + 2)
    paths = []
    fig, ax = plt.subplots(figsize=(width, 3.6), dpi=120)
    ax.bar(x - 0.2, [_val(r, "completion_pct") for r in rows], 0.4, label="Episode Completion", color="#9ecae1",
           yerr=_ci_err(rows, "completion_pct", "completion_ci"), capsize=2, ecolor="#555555")
    ax.bar(x + 0.2, [_val(r, "success_pct") for r in rows], 0.4, label="Task Success", color="#3182bd",
           yerr=_ci_err(rows, "success_pct", "success_ci"), capsize=2, ecolor="#222222")
    ax.set_ylabel("% of trials (Wilson 95 % CI)")
    ax.set_ylim(0, 105)
    ax.set_xticks(x, names, rotation=20, ha="right", fontsize=8)
    paths.append(_save(fig, ax, "In-distribution completion and success", out / "success.png"))

    gen = tables["generalization"]
    shapes = list(gen["shapes"])
    zs = list(gen["rows"])
    if shapes and zs:
        fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(zs) + 2), 3.6), dpi=120)
        xs = np.arange(len(zs))
        w = 0.8 / len(shapes)
        for i, shape in enumerate(shapes):
            cells = [r["per_shape"][shape] for r in zs]
            ax.bar(xs - 0.4 + w * (i + 0.5), [_val(c, "success_pct") for c in cells], w, label=shape,
                   yerr=_ci_err(cells, "success_pct", "success_ci"), capsize=2, ecolor="#222222")
        ax.set_ylabel("Task Success, % (Wilson 95 % CI)")
        ax.set_ylim(0, 105)
        ax.set_xticks(xs, [r["name"] for r in zs], rotation=20, ha="right", fontsize=8)
        paths.append(_save(fig, ax, "Zero-shot task success per unseen shape", out / "zero_shot.png"))

    fig, ax = plt.subplots(figsize=(width, 3.6), dpi=120)
    ax.bar(x, [_val(r, "mean_peak_force_n") for r in rows], 0.6, color="#e6550d",
           yerr=[0.0 if r.get("peak_force_std_n") is None else r["peak_force_std_n"] for r in rows], capsize=2)
    ax.axhline(excellent_force, color="#31a354", ls="--", lw=1, label=f"{excellent_force:g} N (quality 3 below)")
    ax.axhline(unsafe_force, color="#de2d26", ls="--", lw=1, label=f"{unsafe_force:g} N (unsafe at or above)")
    ax.set_ylabel("mean peak ||F||max ± std (N), completed")
    ax.set_xticks(x, names, rotation=20, ha="right", fontsize=8)
    paths.append(_save(fig, ax, "In-distribution peak chisel force", out / "peak_force.png"))
    return paths
