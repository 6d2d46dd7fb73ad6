"""``dpaftg bench safety``: the whole safety-filter call per QP backend, along closed-loop trajectories and on
independent random states of the two-arm cell (see ``dpaftg_ctrl.safety.benchmark``)."""

from __future__ import annotations

import argparse
import json

BENCH = "dpaftg_ctrl.safety.benchmark"  # the benchmark lives with the safety package, reached by reference


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("safety", help="safety filter: time per call, constraint violations, share modified")
    p.add_argument("--samples", type=int, default=10_000, help="states per set (trajectory and random)")
    p.add_argument("--cell", default="configs/cells/sim_pair.yaml", help="cell config (two arms)")
    p.add_argument("--backends", default=None,
                   help="comma-separated QP backends (default: osqp and every other installed one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="write the figures here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config.cell import load_cell_config
    from dpaftg_ctrl.refs import resolve

    cfg = load_cell_config(args.cell)
    backends = args.backends.split(",") if args.backends else \
        ["osqp", *[b for b in resolve("dpaftg_ctrl.safety.backends:available_backends")() if b != "osqp"]]
    report = resolve(f"{BENCH}:run_benchmark")(cfg, samples=args.samples, backends=backends, seed=args.seed)
    print(resolve(f"{BENCH}:format_report")(report))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(report, fh, indent=2)
        print(f"wrote {args.json}")
    return 0
