"""Where DPA-FTG's chisel arrives after the approach, beside the demonstration: tip position and tool angles.

    .venv/bin/python tools/approach_pose.py --policy CKPT --data DEMOS.zarr --episode 1 [--episode 4] [--at 2.5]

For each training episode the demonstration's own pose at ``--at`` seconds is set beside two closed-loop runs
of the same shape and seed: pi_motion driven by the demonstration's codes (the oracle of
``tools/oracle_skills.py``) and by the policy's planner. Angles of the chisel_tip frame: pitch of the shaft
below horizontal, its heading (yaw, deg) and the roll of the blade about the shaft (0: level). A learned
approach that lands at one pose whatever the episode, and not at the demonstrations', is a replayed mean,
not feedback: docs/learning.md's fifth round was read with it.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle_skills import CELL, demonstration_codes, oracle_plan

from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.policies.data.episodes import load_episodes
from dpaftg_ctrl.policies.expert.expert import ScriptedExpert
from dpaftg_ctrl.policy_registry import load_policy
from dpaftg_ctrl.runtime.session import SimSession


def tool_angles(pose: np.ndarray) -> tuple[float, float, float]:
    """(pitch, yaw, roll) in degrees of a chisel_tip pose (z along the shaft, x up from the blade)."""
    shaft, up = pose[:3, 2], pose[:3, 0]
    side = np.cross([0.0, 0.0, 1.0], shaft)
    side /= max(float(np.linalg.norm(side)), 1e-12)
    return (math.degrees(math.asin(-shaft[2])), math.degrees(math.atan2(shaft[1], shaft[0])),
            math.degrees(math.asin(float(np.clip(np.dot(up, side), -1.0, 1.0)))))


def inside_outline(tip_xy: np.ndarray, polygon: np.ndarray) -> float:
    """Signed distance (m) of a point from a polygon's outline: positive inside (over the sheet), negative
    outside (on the substrate)."""
    poly = np.asarray(polygon, dtype=np.float64)[:, :2]
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", tip_xy - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    dist = float(np.min(np.linalg.norm(a + t[:, None] * ab - tip_xy, axis=1)))
    crossings = 0  # even-odd rule
    for (x0, y0), (x1, y1) in zip(a, b, strict=True):
        if (y0 > tip_xy[1]) != (y1 > tip_xy[1]) and tip_xy[0] < x0 + (tip_xy[1] - y0) * (x1 - x0) / (y1 - y0):
            crossings += 1
    return dist if crossings % 2 else -dist


def closed_loop_pose(cell: str, checkpoint: str, data: str, index: int, at: float, *, oracle: bool,
                     planner_latency: float) -> tuple[np.ndarray, np.ndarray]:
    """The chisel tip pose at ``at`` s of a run of the episode's shape and seed (oracle codes or the planner),
    and the sheet's outline then (world frame, privileged: for diagnosis)."""
    policy = load_policy(checkpoint, load_cell_config(cell))
    attrs, codes = demonstration_codes(policy, data, index)
    if oracle:
        policy.plan = oracle_plan(policy, codes, float(attrs.get("control_hz", 60.0)))  # type: ignore[method-assign]
    fk = ScriptedExpert(load_cell_config(cell))
    session = SimSession(cell, policy, attrs["shape"], planner_latency=planner_latency)
    poses: list[tuple[float, np.ndarray]] = []
    trace_of = session.trace

    def trace() -> Any:
        tr = trace_of()
        add = tr.add

        def logged(info: Any) -> bool:
            if info.obs is not None:
                q = info.obs.joints[fk.chisel_arm].q
                poses.append((info.t, fk.ctl[fk.chisel_arm].pose(q)))
            return add(info)
        tr.add = logged  # type: ignore[method-assign]
        return tr

    session.trace = trace  # type: ignore[method-assign]
    try:
        session.run(int(attrs["seed"]), at + 0.05)
        polygon = np.asarray(session.cell.task_context()["polygon"], dtype=np.float64)
    finally:
        session.close()
    return min(poses, key=lambda p: abs(p[0] - at))[1], polygon


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a DPA-FTG checkpoint directory")
    ap.add_argument("--data", required=True, help="the demonstrations (an episode store)")
    ap.add_argument("--episode", type=int, action="append", required=True, help="index among complete episodes")
    ap.add_argument("--at", type=float, default=2.5, help="time of the pose, s (the end of the approach)")
    ap.add_argument("--planner-latency", type=float, default=0.1)
    ap.add_argument("--cell", default=CELL)
    args = ap.parse_args()
    fk = ScriptedExpert(load_cell_config(args.cell))
    spec, episodes = load_episodes(args.data, with_images=False)
    order = list(spec.robot_order)
    first = sum(spec.dofs[:order.index(fk.chisel_arm)])
    dof = spec.dofs[order.index(fk.chisel_arm)]
    for index in args.episode:
        if not 0 <= index < len(episodes):
            print(f"approach_pose: {args.data} has {len(episodes)} complete episodes, no episode {index}")
            return 2
        ep = episodes[index]
        step = min(round(args.at * 60.0), len(ep) - 1)
        rows = [("demonstration", fk.ctl[fk.chisel_arm].pose(ep.q[step, first:first + dof]))]
        for label, oracle in (("oracle codes", True), ("planner", False)):
            # the same seed draws the same sheet: the runs' outline is the demonstration's too
            pose, polygon = closed_loop_pose(args.cell, args.policy, args.data, index, args.at, oracle=oracle,
                                             planner_latency=args.planner_latency)
            rows.append((label, pose))
        for label, pose in rows:
            pitch, yaw, roll = tool_angles(pose)
            tip = np.round(pose[:3, 3] * 1000.0, 1)
            inside = 1000.0 * inside_outline(pose[:2, 3], polygon)
            print(f"episode {index} {label:14s} t {args.at:.2f} s: tip {tip} mm ({inside:+5.1f} mm inside the "
                  f"sheet's outline), pitch {pitch:5.1f}, yaw {yaw:6.1f}, roll {roll:5.1f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
