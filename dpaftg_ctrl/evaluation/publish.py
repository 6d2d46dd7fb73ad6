"""``dpaftg report``: an evaluation directory's trials re-aggregated into a docs/results/-style report in another
directory (results.json, trials.json, tables.md/json, plots, provenance.json), joined with the pipeline's stage
times (``dpaftg reproduce``'s timings.json) and the author's notes on where the simulation differs from the
paper.

An evaluation directory holds ``eval_config.json`` (the protocol as it ran, the cell, ``--quick``), its
``trials/`` files and ``eval_runs.json``; nothing is run again.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dpaftg_ctrl.evaluation.protocol import EvalProtocol
from dpaftg_ctrl.evaluation.runner import load_trial_rows, order_rows, write_json

__all__ = ["CONFIG_FILE", "RUNS_FILE", "load_eval_dir", "publish", "save_eval_config"]

CONFIG_FILE = "eval_config.json"
RUNS_FILE = "eval_runs.json"


def save_eval_config(out: Path, protocol: EvalProtocol, *, cell: str, quick: bool,
                     max_duration: float | None) -> None:
    write_json(out / CONFIG_FILE, {"protocol": protocol.model_dump(mode="json"), "cell": cell, "quick": quick,
                                   "max_duration": max_duration})


def load_eval_dir(eval_dir: Path) -> tuple[EvalProtocol, dict[str, Any], list[dict[str, Any]]]:
    """The protocol, the run settings and every trial row found (protocol order) of an evaluation directory."""
    path = eval_dir / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not an evaluation directory (run `dpaftg eval --out {eval_dir}` first)")
    cfg = json.loads(path.read_text())
    protocol = EvalProtocol.model_validate(cfg["protocol"])
    trials = protocol.trials(bool(cfg.get("quick")))
    rows = order_rows(list(load_trial_rows(eval_dir, trials).values()), trials)
    if not rows and (eval_dir / "trials.json").is_file():
        rows = json.loads((eval_dir / "trials.json").read_text())
    return protocol, cfg, rows


def _read_list(path: Path | None) -> list[dict[str, Any]]:
    if path is None or not path.is_file():
        return []
    data = json.loads(path.read_text())
    return data if isinstance(data, list) else []


def publish(eval_dir: str | Path, out: str | Path, *, timings: str | Path | None = None,
            notes: str | Path | None = None, plots: bool = True) -> dict[str, Any]:
    """Write the report of ``eval_dir`` into ``out``; the tables."""
    from dpaftg_ctrl.evaluation.outputs import write_outputs

    eval_dir, out = Path(eval_dir), Path(out)
    protocol, cfg, rows = load_eval_dir(eval_dir)
    if not rows:
        raise ValueError(f"{eval_dir}: no finished trials to report")
    stages = _read_list(Path(timings) if timings else None)
    note_text = Path(notes).read_text() if notes else None
    runs = _read_list(eval_dir / RUNS_FILE)
    expected = len(protocol.trials(bool(cfg.get("quick"))))
    prov = {"eval_dir": str(eval_dir), "eval_runs": runs, "stages": stages,
            "trials": {"expected": expected, "found": len(rows)}}
    return write_outputs(rows, protocol, out, cell=cfg.get("cell", ""), quick=bool(cfg.get("quick")), plots=plots,
                         provenance=prov, notes=note_text)
