"""``dpaftg bench baselines``: plan and act cost of DP-Vanilla, DP with force, RDP and BC on this machine."""

from __future__ import annotations

import argparse
import json

BENCH = "dpaftg_ctrl.policies.baselines.bench:bench_baselines"


def _run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.refs import resolve

    res = resolve(BENCH)(args.cell, plans=args.plans, ticks=args.ticks,
                          names=tuple(args.policy) if args.policy else None)
    print(f"baselines on {res['cell']} (torch {res['torch']}, {res['threads']} threads), untrained weights:")
    for name, r in res["policies"].items():
        p, a = r["plan_ms"], r["act_us"]
        print(f"{name:<9} plan median {p['median']:8.2f} ms  p99 {p['p99']:8.2f} ms | act at {r['act_hz']:g} Hz "
              f"median {a['median']:8.1f} us  p99 {a['p99']:8.1f} us | payload {r['payload_shape']}, "
              f"{r['parameters'] / 1e6:.2f} M parameters")
    if args.train_step:
        step = resolve("dpaftg_ctrl.policies.baselines.bench:train_step_seconds")
        res["train_step"] = {}
        for name in res["policies"]:
            r = step(name, args.cell)
            res["train_step"][name] = r
            print(f"{name:<9} training step (batch {r['batch']}, {r['cameras']} cameras at "
                  f"{r['image_size'][0]}x{r['image_size'][1]}): {r['step_s']:.2f} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.policy_registry import policy_names

    baselines = policy_names("baseline")
    p = sub.add_parser("baselines", help=f"plan and act cost of the baselines ({', '.join(baselines)})")
    p.add_argument("--cell", default="configs/cells/sim_pair.yaml")
    p.add_argument("--policy", action="append", choices=baselines)
    p.add_argument("--plans", type=int, default=20)
    p.add_argument("--ticks", type=int, default=2000)
    p.add_argument("--train-step", action="store_true", help="also time one training step per policy")
    p.add_argument("--json", help="write the figures as JSON here")
    p.set_defaults(func=_run)
