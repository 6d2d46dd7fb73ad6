"""``dpaftg demo``: the main job for a new user -- the simulated cell doing the task, end to end.

It validates the shipped cells, then runs the shipped DPA-FTG checkpoint on a training shape and on an unseen
shape, with the scripted expert beside it as the reference, through the same lockstep runtime, safety shield
and metrics as every policy. Each run writes its results.json, force-profile plot and (for DPA-FTG) an
animated GIF under ``--out``; the demo prints one table of all of them and writes it as ``--out/results.json``.
Without a shipped checkpoint it says so and runs the expert alone.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT_CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "cells"
PLANNER_LATENCY = 0.1  # s, as in configs/eval/paper.yaml: deterministic, and what the planner is trained for
COLUMNS = ("policy", "shape", "outcome", "quality", "peak_force_n", "duration_s", "released", "real_time_factor")


def _validate_cells(configs: Path) -> bool:
    from dpaftg_ctrl.config import ConfigError, load_cell_config

    cells = sorted(configs.glob("*.yaml"))
    if not cells:
        print(f"no cell configs under {configs}", file=sys.stderr)
        return False
    for path in cells:
        try:
            cfg = load_cell_config(path)
        except ConfigError as exc:
            print(exc, file=sys.stderr)
            return False
        print(f"cell {cfg.name}: {len(cfg.robots)} robots, {len(cfg.force_sensors)} F/T, {len(cfg.cameras)} "
              f"cameras, {len(cfg.grippers)} grippers ({path})")
    return True


def _table(rows: list[dict]) -> str:
    def cell(v: object) -> str:
        return "-" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v))

    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in COLUMNS) + " |" for r in rows]
    return "\n".join(lines)


def _demo(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.cli import main
    from dpaftg_ctrl.refs import resolve

    shipped_checkpoint = resolve("dpaftg_ctrl.policies.shipped:shipped_checkpoint")

    configs = Path(args.configs)
    if not _validate_cells(configs):
        return 2
    policies = ["expert"]
    try:
        shipped_checkpoint("dpaftg")
        policies.append("dpaftg")
    except FileNotFoundError as exc:
        print(f"{exc}; the demo runs the scripted expert alone", file=sys.stderr)
    out = Path(args.out)
    rows: list[dict] = []
    for shape in args.shapes.split(","):
        for policy in policies:
            run_out = out / policy / shape
            argv = ["sim", "--cell", str(configs / "sim_pair.yaml"), "--policy", policy, "--shape", shape,
                    "--episodes", "1", "--seed", str(args.seed), "--out", str(run_out),
                    "--planner-latency", str(PLANNER_LATENCY), "--max-duration", str(args.max_duration), "--quiet"]
            if policy != "expert":
                argv.append("--video")
            code = main(argv)
            if code != 0:
                return code
            for row in json.loads((run_out / "results.json").read_text()):
                rows.append({"policy": policy, **row, "dir": str(run_out)})
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    print(_table(rows))
    print(f"force profiles, videos and per-run results under {out}/<policy>/<shape>/")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the shipped DPA-FTG and the expert in the simulated cell (the main job)")
    p.add_argument("--out", default="runs/demo", help="output directory (results.json, plots, videos)")
    p.add_argument("--shapes", default="square,hexagon", help="comma-separated shapes: a training and an unseen one")
    p.add_argument("--seed", type=int, default=100, help="episode seed (the evaluation protocol's first trial)")
    p.add_argument("--max-duration", type=float, default=40.0, help="simulated seconds per episode at most")
    p.add_argument("--configs", default=str(ROOT_CONFIGS), help=argparse.SUPPRESS)
    p.set_defaults(func=_demo)
