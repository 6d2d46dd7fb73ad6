"""From scored rows to the report's files, in the layout of docs/results/:

- ``results.json``: the summary per entry and set (``results.build_results``, the form issue 11 fixes);
- ``trials.json``: every trial's row (with the speed metric), in the protocol's order;
- ``tables.json`` and ``tables.md``: the paper's Tables 1-5 with ours beside them, paired comparisons,
  agreement checks, provenance;
- ``success.png``, ``zero_shot.png``, ``peak_force.png``;
- ``provenance.json``: commit, machine, the exact commands and their wall times.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dpaftg_ctrl.evaluation.aggregate import apply_speed_reference, build_tables, reference_times
from dpaftg_ctrl.evaluation.agreement import compare_with_paper
from dpaftg_ctrl.evaluation.plots import plot_bars
from dpaftg_ctrl.evaluation.protocol import EvalProtocol
from dpaftg_ctrl.evaluation.provenance import git_state, render_provenance
from dpaftg_ctrl.evaluation.report import render_markdown
from dpaftg_ctrl.evaluation.results import build_results, validate_results
from dpaftg_ctrl.evaluation.runner import write_json

__all__ = ["write_outputs"]


def write_outputs(rows: Sequence[dict[str, Any]], protocol: EvalProtocol, out: str | Path, *, cell: str,
                  quick: bool = False, plots: bool = True, provenance: Mapping[str, Any] | None = None,
                  notes: str | None = None) -> dict[str, Any]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    refs = reference_times(rows, protocol)
    scored = apply_speed_reference(rows, refs)
    write_json(out / "trials.json", scored)
    sets = {k: v[0] for k, v in protocol.shape_sets(quick).items()}
    tables = build_tables(scored, protocol, shapes=sets)
    tables["reference_times_s"] = refs
    tables["entries"] = {n: protocol.spec_of(n) for n in dict.fromkeys(r["entry"] for r in scored)}
    tables["cell"], tables["quick"] = cell, quick
    tables["agreement"] = compare_with_paper(tables)
    prov = {"generated": time.strftime("%Y-%m-%d %H:%M:%S"), "git": git_state(), **dict(provenance or {})}
    write_json(out / "tables.json", tables)
    results = build_results(tables, meta={"protocol": protocol.name, "quick": quick, "cell": cell,
                                          "intervals": "Wilson score, 95 %", "commit": prov["git"].get("commit"),
                                          "trials_file": "trials.json"})
    faults = validate_results(results, shapes=tuple(Path(s).stem for s in sets["zero_shot"]),
                              full_method=protocol.full_name)
    if faults:  # a bug of ours, not of the input: refuse to write a results.json that breaks its form
        raise RuntimeError("results.json would not conform: " + "; ".join(faults[:5]))
    write_json(out / "results.json", results)
    write_json(out / "provenance.json", prov)
    md = render_markdown(tables, refs=refs, cell=cell, quick=quick, notes=notes)
    md += "\n## How these numbers were made\n\n" + "\n".join(render_provenance(prov)) + "\n"
    (out / "tables.md").write_text(md)
    if plots:
        plot_bars(tables, out, excellent_force=protocol.quality.excellent_force,
                  unsafe_force=protocol.quality.unsafe_force)
    return tables
