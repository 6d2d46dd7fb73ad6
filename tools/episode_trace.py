"""One simulated episode, second by second: where the chisel is and what it was asked to do, the bonds, the grasp.

    .venv/bin/python tools/episode_trace.py --policy CKPT|dpaftg|expert --shape square --seed 106 [--json OUT]

Each row (one per simulated second) holds the chisel tip (world, m) and its height over the substrate, the
contact force, the tip velocity the policy asked for and the one the shield passed (both through the chisel
arm's Jacobian, mm/s), the skills of the plans published in that second, the bonds released, the sheet's lift,
whether the gripper holds it and the load on the grasp, the gripper TCP; the task events (grasps, gouges,
slips) are listed with their times. docs/learning.md's ninth round was read with it. The expert runs with the
demonstrations' options (glide approach, 25 mm/s entry, 20 mm standoff). Reads the simulator's state: a
diagnosis, never an input of a policy.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from dpaftg_ctrl.runtime.session import SimSession, parse_policy_options

CELL = "configs/cells/sim_pair.yaml"
EXPERT_OPTIONS = {"approach": "glide", "entry_speed": 0.025, "standoff": 0.02}


def trace_episode(policy: str, shape: str, seed: int, duration: float = 40.0, *, cell: str = CELL,
                  planner_latency: float = 0.1, options: dict[str, Any] | None = None) -> dict[str, Any]:
    """``options``: the learned policy's load options (e.g. ``{"sampler": "ddpm"}``); the expert always runs
    with the demonstrations' strategy options."""
    session = SimSession(cell, policy, shape, EXPERT_OPTIONS if policy == "expert" else dict(options or {}),
                         planner_latency=planner_latency)
    world = session.cell.stepper
    chisel = world.arms["chisel_arm"]
    gripper_arm = world.arms["gripper_arm"]
    ticks: list[dict[str, Any]] = []

    def on_tick(info: Any) -> bool:
        sig = world.current_signals()
        chisel.model.update(chisel.q)
        jac = chisel.model.frame_jacobian("chisel_tip")[:3]
        asked = info.action.joint_velocities["chisel_arm"] if info.action is not None else np.zeros(len(chisel.q))
        passed = np.asarray(info.command.get("chisel_arm", np.zeros(len(chisel.q))))
        ticks.append({
            "t": info.t, "tip": np.array(getattr(sig, "tip", np.zeros(3))), "height": -sig.tip_depth,
            "force": np.array(sig.force_world), "asked": jac @ asked, "passed": jac @ passed,
            "skill": info.plan.plan.info.get("skill", -1) if info.plan is not None else -1,
            "released": sig.released, "lift": sig.sheet_lift, "grasped": bool(sig.grasped),
            "grip_load": float(sig.grip_load),
            "gripper_tcp": gripper_arm.model.forward(gripper_arm.q, "gripper_tcp")[:3, 3].copy(),
            "separated": bool(sig.separated)})
        return bool(sig.separated)

    try:
        result = session.runner().run_episode(duration, seed=seed, on_tick=on_tick)
        events = [e for e in world.current_signals().events if e["kind"] != "bond_release"]
    finally:
        session.close()
    return {"policy": policy, "shape": shape, "seed": seed, "completed": bool(result.completed),
            "abort_reason": result.abort_reason, "events": events, "seconds": per_second(ticks)}


def per_second(ticks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The tick at the start of every second, with the means of the commanded velocities over that second and
    the skills published in it."""
    if not ticks:
        return []
    t = np.array([k["t"] for k in ticks])
    rows = []
    for second in np.arange(t[0], t[-1], 1.0):
        sel = [k for k, tk in zip(ticks, t, strict=True) if second <= tk < second + 1.0]
        first = sel[0]
        rows.append({
            "t": round(float(first["t"] - t[0]), 2), "tip_m": np.round(first["tip"], 4).tolist(),
            "height_mm": round(1e3 * first["height"], 1), "force_n": np.round(first["force"], 1).tolist(),
            "asked_mm_s": np.round(1e3 * np.mean([k["asked"] for k in sel], axis=0), 1).tolist(),
            "passed_mm_s": np.round(1e3 * np.mean([k["passed"] for k in sel], axis=0), 1).tolist(),
            "skills": sorted({int(k["skill"]) for k in sel}), "released": int(first["released"]),
            "lift_mm": round(1e3 * first["lift"], 1), "grasped": first["grasped"],
            "grip_load_n": round(first["grip_load"], 1), "gripper_tcp_m": np.round(first["gripper_tcp"], 3).tolist(),
            "separated": first["separated"]})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", required=True, help="a checkpoint directory, a registered name, or expert")
    ap.add_argument("--shape", required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--json", help="write the trace here too")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="a load option of the learned policy (repeatable; e.g. sampler=ddpm), YAML-typed")
    args = ap.parse_args()
    trace = trace_episode(args.policy, args.shape, args.seed, args.duration,
                          options=parse_policy_options(args.option))
    print(f"{args.policy} {args.shape} seed {args.seed}: completed {trace['completed']} {trace['abort_reason']}")
    for e in trace["events"]:
        print("  event", e)
    for r in trace["seconds"]:
        print(f"t {r['t']:5.1f} tip {r['tip_m']} h {r['height_mm']:+6.1f} mm F {r['force_n']} asked {r['asked_mm_s']}"
              f" passed {r['passed_mm_s']} skills {r['skills']} bonds {r['released']:2d} lift {r['lift_mm']:5.1f} mm"
              f" held {int(r['grasped'])} load {r['grip_load_n']:5.1f} N tcp {r['gripper_tcp_m']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(trace, fh, indent=1)


if __name__ == "__main__":
    main()
