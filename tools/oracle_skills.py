"""DPA-FTG's pi_motion driven by the demonstration's own skills (the oracle), or its planner scored against them.

    .venv/bin/python tools/oracle_skills.py --policy CKPT --data DEMOS.zarr --episode 1 [--planner]

The episode's shape and seed are run again in the simulated cell (same world, same bonds). Without
``--planner`` every plan publishes the VQ code of the demonstration's window starting ``lead_steps`` after the
plan, by time: pi_motion is given the skills the expert used, so a failure is the low level's (or the
codebook's: a move no code holds). With ``--planner`` the policy's own planner drives, and each of its plans
is set beside the oracle's code at the same time (agreement; the oracle's timing drifts from a closed loop's,
so read it with the run's phases). Privileged (the demonstration's future): for diagnosis only, never a policy.
docs/learning.md's rounds were read with it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.metrics import episode_metrics
from dpaftg_ctrl.policies.data.episodes import load_episodes
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policies.training.stages import window_latents
from dpaftg_ctrl.policy import Plan
from dpaftg_ctrl.policy_registry import load_policy
from dpaftg_ctrl.recording import EpisodeStore
from dpaftg_ctrl.runtime.session import SimSession

CELL = "configs/cells/sim_pair.yaml"


def demonstration_codes(policy: Any, data: str, index: int) -> tuple[dict[str, Any], np.ndarray]:
    """The episode's attrs and the code index of its window starting at every control step."""
    store = EpisodeStore(data, mode="r")
    names = store.episodes()
    if not 0 <= index < len(names):
        raise ValueError(f"{data} has {len(names)} episodes, no episode {index}")
    attrs = dict(store.read(names[index]).attrs)
    _, episodes = load_episodes(data, with_images=False)  # in the store's order of complete episodes
    episode = episodes[index]
    norms = NormalizerSet.from_dict(policy.meta["normalizers"])
    horizon = policy.cfg.data.horizon
    starts = torch.arange(0, len(episode.action) - horizon + 1)[:, None]
    _, ids = window_latents(policy.model, [episode], norms, starts, torch.zeros(len(starts), dtype=torch.long),
                            device=torch.device("cpu"))
    return attrs, ids[:, 0].numpy()


def oracle_plan(policy: Any, codes: np.ndarray, hz: float, *, use_planner: bool = False,
                log: list[tuple[float, int, int]] | None = None) -> Any:
    """A ``plan`` for ``policy`` publishing, by time since its first call, the demonstration's code of the window
    ``lead_steps`` ahead (or, with ``use_planner``, the policy's own plan); ``log`` gets (t, oracle, published)."""
    codebook = policy._codebook
    own_plan = policy.plan
    lead = policy.cfg.planner.lead_steps
    t0: list[float] = []

    def plan(slow_obs: Any) -> Plan:
        if not t0:
            t0.append(slow_obs.stamp)
        step = round((slow_obs.stamp - t0[0]) * hz) + lead
        k = int(codes[min(max(step, 0), len(codes) - 1)])
        if use_planner:
            p = own_plan(slow_obs)
            if log is not None:
                log.append((slow_obs.stamp - t0[0], k, int(p.info.get("skill", -1))))
            return p
        if log is not None:
            log.append((slow_obs.stamp - t0[0], k, k))
        return Plan(slow_obs.stamp, codebook[k].copy(), {"skill": k, "sampler": "oracle"})
    return plan


def run(cell: str, policy_path: str, data: str, index: int, *, use_planner: bool, max_duration: float,
        planner_latency: float) -> dict[str, Any]:
    policy = load_policy(policy_path, load_cell_config(cell))
    attrs, codes = demonstration_codes(policy, data, index)
    log: list[tuple[float, int, int]] = []  # (t, oracle code, published code)
    policy.plan = oracle_plan(policy, codes, float(attrs.get("control_hz", 60.0)),  # type: ignore[method-assign]
                              use_planner=use_planner, log=log)
    session = SimSession(cell, policy, attrs["shape"], planner_latency=planner_latency)
    try:
        out = session.run(int(attrs["seed"]), max_duration)
    finally:
        session.close()
    m = episode_metrics(out.record)
    releases = [round(float(e.get("t", 0.0)), 2) for e in out.record.events if e.get("kind") == "bond_release"]
    agree = float(np.mean([o == p for _, o, p in log])) if log else float("nan")
    return {"policy": policy_path, "episode": index, "shape": attrs["shape"], "seed": attrs["seed"],
            "driver": "planner" if use_planner else "oracle", "released": len(releases), "release_times": releases,
            "success": m["success"], "completed": m["completed"], "peak_force_n": m["peak_force_n"],
            "duration_s": m["duration_s"], "outcome": m.get("outcome"), "abort_reason": m.get("abort_reason"),
            "agreement": agree, "plans": [list(r) for r in log]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a DPA-FTG checkpoint directory")
    ap.add_argument("--data", required=True, help="the demonstrations (an episode store)")
    ap.add_argument("--episode", type=int, action="append", required=True, help="index among complete episodes")
    ap.add_argument("--planner", action="store_true", help="drive with the planner; score it against the oracle")
    ap.add_argument("--max-duration", type=float, default=45.0)
    ap.add_argument("--planner-latency", type=float, default=0.1)
    ap.add_argument("--cell", default=CELL)
    ap.add_argument("--json", type=Path, help="also write the runs here")
    args = ap.parse_args()
    rows = []
    for index in args.episode:
        try:
            r = run(args.cell, args.policy, args.data, index, use_planner=args.planner,
                    max_duration=args.max_duration, planner_latency=args.planner_latency)
        except ValueError as exc:
            print(f"oracle_skills: {exc}")
            return 2
        rows.append(r)
        print(f"episode {index} ({r['shape']} seed {r['seed']}, {r['driver']}): released {r['released']}, "
              f"success {r['success']}, peak {r['peak_force_n']} N, {r['duration_s']} s {r['outcome']} "
              f"{r['abort_reason']}; agreement with the oracle {r['agreement']:.0%}; releases at {r['release_times']}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
