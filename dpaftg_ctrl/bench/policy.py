"""``dpaftg bench policy``: pi_motion tick time and DPA-FTG planner latency (DDPM-100 and DDIM) on this CPU."""

from __future__ import annotations

import argparse
import json

BENCH = "dpaftg_ctrl.policies.bench:bench_policy"


def _run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.refs import resolve

    res = resolve(BENCH)(args.cell, ticks=args.ticks, plans=args.plans, ddpm_plans=args.ddpm_plans,
                          ddim_steps=args.ddim_steps, planner_threads=args.threads, config=args.config)
    m, p = res["motion_tick_us"], res["planner_ms"]
    s = res["setup"]
    print(f"DPA-FTG on {s['cell']}: {len(s['cameras'])} cameras at {s['image_size'][0]}x{s['image_size'][1]}, "
          f"action {s['action_dim']}, latent {s['latent_dim']}, GRU {s['hidden']}, torch {s['torch']}")
    print(f"pi_motion tick        median {m['median']:8.1f} us   p99 {m['p99']:8.1f} us   ({m['n']} ticks, 1 thread)")
    for key, label in (("ddpm100", "planner DDPM-100"), ("ddim", f"planner DDIM-{p['ddim']['steps']}")):
        print(f"{label:<21} median {p[key]['median']:8.2f} ms   p99 {p[key]['p99']:8.2f} ms   ({p[key]['n']} plans)")
    print(f"  image encoder       median {p['image_encoder']['median']:8.2f} ms;  one denoising step median "
          f"{p['denoise_step']['median']:.3f} ms")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("policy", help="pi_motion tick time and planner latency (DDPM-100, DDIM)")
    p.add_argument("--cell", default="configs/cells/sim_pair.yaml")
    p.add_argument("--config", help="policy YAML (default: the built-in defaults = configs/policies/dpaftg.yaml)")
    p.add_argument("--ticks", type=int, default=5000)
    p.add_argument("--plans", type=int, default=30, help="DDIM plans to time")
    p.add_argument("--ddpm-plans", type=int, default=8, help="DDPM-100 plans to time")
    p.add_argument("--ddim-steps", type=int, help="override the config's DDIM steps")
    p.add_argument("--threads", type=int, help="torch threads of the planner (default: torch's)")
    p.add_argument("--json", help="write the figures as JSON here")
    p.set_defaults(func=_run)
