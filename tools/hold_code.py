"""What pi_motion does with one skill held: a DPA-FTG policy on one draw with its plans replaced by code K
between two times (a diagnosis that overrides the planner; never a run-time option).

    .venv/bin/python tools/hold_code.py --policy dpaftg --shape square --seed 106 --start 3.8 --stop 6.0 [--code K]

Prints, per code (every code without --code), how far the chisel's tip travelled along the world y axis
while the code was held and the bonds released by the end. docs/learning.md item 49 was read with it. Reads
the simulator's state: a diagnosis, never an input of a policy.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from dpaftg_ctrl.policy import Plan
from dpaftg_ctrl.runtime.session import SimSession
from dpaftg_ctrl.types import SlowObservation

CELL = "configs/cells/sim_pair.yaml"


def hold(policy: str, shape: str, seed: int, code: int, *, start: float, stop: float, cell: str = CELL
         ) -> dict[str, float]:
    session = SimSession(cell, policy, shape, {}, planner_latency=0.1)
    learned = session.policy
    if not hasattr(learned, "_codebook"):
        session.close()
        raise SystemExit(f"{policy}: not a DPA-FTG policy with a codebook")
    plan_of = learned.plan

    def plan(obs: SlowObservation) -> Plan:
        made = plan_of(obs)
        if start <= obs.stamp < stop:
            return Plan(obs.stamp, learned._codebook[code].copy(), {"skill": code})
        return made

    learned.plan = plan
    world = session.cell.stepper
    ys: list[float] = []
    released = [0]

    def on_tick(info: Any) -> bool:
        sig = world.current_signals()
        if start <= info.t <= stop:
            ys.append(float(np.asarray(sig.tip)[1]))
        released[0] = int(sig.released)
        return info.t > stop + 0.5
    try:
        session.runner().run_episode(stop + 1.0, seed=seed, on_tick=on_tick)
    finally:
        session.close()
    return {"code": code, "y_min_m": min(ys), "y_max_m": max(ys), "released": released[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="dpaftg", help="a DPA-FTG checkpoint directory or dpaftg")
    ap.add_argument("--shape", required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--start", type=float, required=True, help="s: the first plan replaced")
    ap.add_argument("--stop", type=float, required=True, help="s: plans from here on are the planner's again")
    ap.add_argument("--code", type=int, action="append", help="the code to hold (repeatable); default: all")
    args = ap.parse_args()
    codes = args.code
    if codes is None:
        session = SimSession(CELL, args.policy, args.shape, {})
        codes = list(range(len(session.policy._codebook)))
        session.close()
    for k in codes:
        r = hold(args.policy, args.shape, args.seed, k, start=args.start, stop=args.stop)
        print(f"code {k:2d}: tip y {1e3 * r['y_min_m']:7.1f} .. {1e3 * r['y_max_m']:7.1f} mm, "
              f"{r['released']} bonds released by {args.stop + 0.5:.1f} s")


if __name__ == "__main__":
    main()
