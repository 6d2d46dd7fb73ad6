"""From scored rows to the evaluation's files: results.json (with the speed metric), tables.json, tables.md,
success.png and peak_force.png."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dpaftg_ctrl.evaluation.aggregate import apply_speed_reference, build_tables, reference_times
from dpaftg_ctrl.evaluation.protocol import EvalProtocol
from dpaftg_ctrl.evaluation.report import plot_bars, render_markdown
from dpaftg_ctrl.evaluation.runner import write_json

__all__ = ["write_outputs"]


def write_outputs(rows: Sequence[dict[str, Any]], protocol: EvalProtocol, out: str | Path, *, cell: str,
                  quick: bool = False, plots: bool = True) -> dict[str, Any]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    refs = reference_times(rows, protocol)
    scored = apply_speed_reference(rows, refs)
    write_json(out / "results.json", scored)
    sets = {k: v[0] for k, v in protocol.shape_sets(quick).items()}
    tables = build_tables(scored, protocol, shapes=sets)
    tables["reference_times_s"] = refs
    tables["entries"] = {n: protocol.spec_of(n) for n in dict.fromkeys(r["entry"] for r in scored)}
    tables["cell"], tables["quick"] = cell, quick
    write_json(out / "tables.json", tables)
    (out / "tables.md").write_text(render_markdown(tables, refs=refs, cell=cell, quick=quick))
    if plots:
        plot_bars(tables, out, excellent_force=protocol.quality.excellent_force,
                  unsafe_force=protocol.quality.unsafe_force)
    return tables
