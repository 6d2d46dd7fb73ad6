"""``dpaftg demo``: the main job for a new user -- the simulated cell doing the task, end to end.

It validates the shipped cells, then runs the scripted expert on the simulated cell (through the same
lockstep runtime, safety shield and metrics as every policy) and writes results.json, the force-profile
plot and the episode recording to ``--out``. Parts that are not installed yet are reported, not faked.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

ROOT_CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "cells"


def _demo(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config import ConfigError, load_cell_config

    cells = sorted(Path(args.configs).glob("*.yaml"))
    if not cells:
        print(f"no cell configs under {args.configs}", file=sys.stderr)
        return 2
    for path in cells:
        try:
            cfg = load_cell_config(path)
        except ConfigError as exc:
            print(exc, file=sys.stderr)
            return 2
        print(f"cell {cfg.name}: {len(cfg.robots)} robots, {len(cfg.force_sensors)} F/T, {len(cfg.cameras)} "
              f"cameras, {len(cfg.grippers)} grippers ({path})")
    if importlib.util.find_spec("dpaftg_ctrl.cli.sim") is None:
        print("the simulated cell is not part of this version yet; nothing more to run", file=sys.stderr)
        return 0
    from dpaftg_ctrl.cli import main

    sim_cell = Path(args.configs) / "sim_pair.yaml"
    return main(["sim", "--cell", str(sim_cell), "--policy", "expert", "--shape", args.shape,
                 "--episodes", str(args.episodes), "--seed", str(args.seed), "--out", str(args.out)])


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the simulated cell end to end (the main job for a new user)")
    p.add_argument("--out", default="runs/demo", help="output directory (results.json, plots, episodes)")
    p.add_argument("--shape", default="square")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--configs", default=str(ROOT_CONFIGS), help=argparse.SUPPRESS)
    p.set_defaults(func=_demo)
