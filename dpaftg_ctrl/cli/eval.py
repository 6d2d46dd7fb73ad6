"""``dpaftg eval``: the paper's evaluation protocol in simulation; ``dpaftg reproduce``: the whole pipeline
(collect demonstrations, train DPA-FTG, its ablations and the baselines, evaluate)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dpaftg_ctrl.cli._overrides import add_set_argument

DEFAULT_CELL = "configs/cells/sim_pair.yaml"


def cmd_eval(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config.errors import ConfigError
    from dpaftg_ctrl.evaluation.outputs import write_outputs
    from dpaftg_ctrl.evaluation.protocol import load_protocol
    from dpaftg_ctrl.evaluation.runner import EvalRunner

    try:
        protocol = load_protocol(args.protocol)
    except (ConfigError, OSError) as exc:
        print(f"dpaftg eval: {exc}", file=sys.stderr)
        return 2
    cell = args.cell or protocol.cell or DEFAULT_CELL
    out = Path(args.out)
    if args.tables_only:
        path = out / "results.json"
        if not path.is_file():
            print(f"dpaftg eval: --tables-only needs {path}", file=sys.stderr)
            return 2
        rows = json.loads(path.read_text())
    else:
        runner = EvalRunner(protocol, cell, out, quick=args.quick, max_duration=args.max_duration,
                            resume=args.resume, progress=not args.quiet, jobs=args.jobs, overrides=args.overrides)
        try:
            rows = runner.run()
        except ValueError as exc:  # ConfigError is one  # a policy that cannot be loaded: refused before any trial ran
            print(f"dpaftg eval: {exc}", file=sys.stderr)
            return 2
    tables = write_outputs(rows, protocol, out, cell=cell, quick=args.quick)
    for r in tables["method_comparison"]:
        print(f"{r['name']}: {r['trials']} trials, completion {_pct(r['completion_pct'])}, success "
              f"{_pct(r['success_pct'])}, mean quality {_num(r['mean_quality'])}, mean peak force "
              f"{_num(r['mean_peak_force_n'], 1)} N")
    print(f"-> {out / 'tables.md'}")
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _pct(v: float | None) -> str:
    return "NA" if v is None else f"{v:.1f}%"


def _num(v: float | None, digits: int = 2) -> str:
    return "NA" if v is None else f"{v:.{digits}f}"


def cmd_reproduce(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.evaluation.reproduce import reproduce

    return reproduce(Path(args.out), cell=args.cell, demos_per_shape=args.demos_per_shape, dry_run=args.dry_run,
                     quick=args.quick, stages=args.stage)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="the paper's evaluation in simulation: trials, tables, plots")
    p.add_argument("--cell", default=None, help=f"cell YAML (default: the protocol's, else {DEFAULT_CELL})")
    p.add_argument("--protocol", required=True, help="protocol YAML, e.g. configs/eval/paper.yaml")
    p.add_argument("--out", required=True, help="directory for results.json, tables.md/json and the plots")
    p.add_argument("--quick", action="store_true", help="a small smoke run (the protocol's quick section)")
    p.add_argument("--resume", action="store_true", help="keep the trials already in OUT/results.json")
    p.add_argument("--tables-only", action="store_true", help="recompute the tables from OUT/results.json")
    p.add_argument("--max-duration", type=float, default=None, help="override the simulated seconds per trial")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="worker processes running trials side by side (the same results as --jobs 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_set_argument(p, "the cell file (every trial's)")
    p.set_defaults(func=cmd_eval)
    r = sub.add_parser("reproduce", help="collect demos, train DPA-FTG + ablations + baselines, evaluate")
    r.add_argument("--out", required=True, help="working directory (demos, runs, eval, timings.json)")
    r.add_argument("--cell", default=DEFAULT_CELL)
    r.add_argument("--demos-per-shape", type=int, default=17, help="17 x 3 shapes = the paper's 51 demos")
    r.add_argument("--stage", action="append", choices=("collect", "train", "eval"),
                   help="run only these stages (repeatable); default all")
    r.add_argument("--quick", action="store_true", help="tiny epochs and a quick evaluation (smoke run)")
    r.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    r.set_defaults(func=cmd_reproduce)
