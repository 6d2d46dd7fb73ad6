"""A learned policy beside the scripted expert on one seed: chisel tip, gripper and force over time, one plot.

    .venv/bin/python tools/compare_with_expert.py --policy policies/shipped/dpaftg --shape square --seed 102 \
        --out runs/compare_square_102.png

Both run through the same SimSession (lockstep runtime, safety shield, planner latency 0.1 s); each tick's
chisel tip and gripper TCP positions come from the robot model at the measured joints, the force from the
chisel's F/T. This is how docs/learning.md's diagnosis was read: where the learned path leaves the expert's
(an approach that overshoots, a phase that ends early), not only whether the episode succeeded.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.runtime.session import SimSession
from dpaftg_ctrl.types import Action, FastObservation, SlowObservation

CELL = "configs/cells/sim_pair.yaml"


class Traced(Policy):
    """Passes everything to ``inner`` and keeps, per tick, the tool positions and the chisel force."""

    name = "traced"

    def __init__(self, inner: Policy, models: dict[str, RobotModel], frames: dict[str, str], sensor: str) -> None:
        self.inner, self.models, self.frames, self.sensor = inner, models, frames, sensor
        self.phase_names = getattr(inner, "phase_names", [])
        self.trace: dict[str, list[Any]] = {name: [] for name in frames} | {"force": []}

    @property
    def phase(self) -> int:
        return int(getattr(self.inner, "phase", -1))

    @property
    def requirements(self) -> PolicyRequirements:
        return self.inner.requirements

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)

    def plan(self, slow_obs: SlowObservation) -> Plan:
        return self.inner.plan(slow_obs)

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        for robot, frame in self.frames.items():
            self.trace[robot].append(self.models[robot].forward(fast_obs.joints[robot].q, frame)[:3, 3].copy())
        self.trace["force"].append(np.linalg.norm(fast_obs.wrenches[self.sensor].force))
        return self.inner.act(plan, fast_obs)


def run(policy: str, shape: str, seed: int, duration: float) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    session = SimSession(CELL, policy, shape, planner_latency=0.1)
    try:
        cfg = session.cfg
        models = {rc.name: rc.robot_model() for rc in cfg.robots}
        frames = {rc.name: rc.tool_frame for rc in cfg.robots}
        traced = Traced(session.policy, models, frames, cfg.force_sensors[0].name)
        session.policy = traced
        outcome = session.run(seed, duration)
    finally:
        session.close()
    released = sum(1 for e in outcome.record.events if e.get("kind") == "bond_release")
    summary = {"completed": outcome.record.completed, "released": released, "abort": outcome.result.abort_reason}
    return {k: np.asarray(v) for k, v in traced.trace.items()}, summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a policy name or checkpoint directory")
    ap.add_argument("--shape", default="square")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--max-duration", type=float, default=40.0)
    ap.add_argument("--out", required=True, help="the PNG to write")
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {name: run(spec, args.shape, args.seed, args.max_duration) for name, spec in
            (("expert", "expert"), ("policy", args.policy))}
    robots = [k for k in runs["expert"][0] if k != "force"]
    fig, axes = plt.subplots(3 * len(robots) + 1, 1, figsize=(10, 2.0 * (3 * len(robots) + 1)), sharex=True)
    for name, (trace, summary) in runs.items():
        t = np.arange(len(trace["force"])) / 60.0
        label = f"{name} ({summary['released']} bonds, completed {summary['completed']})"
        for r, robot in enumerate(robots):
            for k, axis in enumerate("xyz"):
                ax = axes[3 * r + k]
                ax.plot(t, trace[robot][:, k], label=label)
                ax.set_ylabel(f"{robot}\n{axis} (m)", fontsize=7)
        axes[-1].plot(t, trace["force"], label=label)
        print(f"{name}: {summary}")
    axes[-1].set_ylabel("|F| chisel (N)", fontsize=7)
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=7)
    axes[0].set_title(f"{args.policy} beside the expert: {args.shape}, seed {args.seed}")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
