"""Where pi_motion takes each tool, phase by phase, when it is given the demonstration's own skills.

    .venv/bin/python tools/motion_drift.py --policy policies/shipped/dpaftg --data DEMOS.zarr --shape square

Teacher-forced: every plan window of every successful demonstration of the shape gets its own VQ code, and
pi_motion (or, with ``--net decoder``, the VQ-VAE's decoder, which reads the code alone) predicts the window's
joint velocities from the demonstration's measured F, q, qdot, its hidden state restarted at each window as at
run time. Each tool's predicted travel, J(q) a dt summed over the steps of a phase, is set beside the
expert's. Per-step losses hide a bias that integrates: a chisel that keeps its stroke but loses 4 mm/s of
advance scores well and never gets under the edge. This is how docs/learning.md's third round was read.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
import zarr

from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.policies.data.episodes import load_episodes
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policies.data.windows import build_windows
from dpaftg_ctrl.policies.training.stages import fast_inputs, window_latents
from dpaftg_ctrl.policy_registry import load_policy
from dpaftg_ctrl.robot_model import RobotModel

CELL = "configs/cells/sim_pair.yaml"


def predicted_actions(policy: Any, norms: NormalizerSet, episode: Any, net: str) -> np.ndarray:
    """(rows, A) joint velocities for the episode's whole plan windows, de-normalised."""
    model, horizon = policy.model, policy.cfg.data.horizon
    ws = build_windows([episode], norms, horizon, horizon)
    z, _ = window_latents(model, [episode], norms, ws.start[:, None], ws.episode, device=torch.device("cpu"))
    with torch.no_grad():
        if net == "decoder":
            pred, _ = model.vqvae.decoder(z[:, 0], horizon)
        else:
            pred, _ = model.motion(z.repeat_interleave(horizon, dim=1), fast_inputs(model, ws))
    dofs = episode.action.shape[1]
    return norms["action"].denormalize(pred[..., :dofs].reshape(-1, dofs).numpy())


def phase_travel(cell: str, policy_path: str, data: str, shape: str, net: str) -> dict[str, Any]:
    cfg = load_cell_config(cell)
    policy = load_policy(policy_path, cfg)
    norms = NormalizerSet.from_dict(policy.meta["normalizers"])
    models = {rc.name: RobotModel(rc.base_pose.matrix(), rc.model) for rc in cfg.robots}
    frames = {rc.name: rc.tool_frame for rc in cfg.robots}
    _, episodes = load_episodes(data, with_images=False)
    group = zarr.open_group(data, mode="r")
    names = sorted(group.group_keys())
    phase_names: list[str] = []
    totals: dict[tuple[str, int], dict[str, Any]] = {}
    used = 0
    for name, episode in zip(names, episodes, strict=True):
        attrs = group[name].attrs
        if attrs.get("shape") != shape or not attrs.get("metrics", {}).get("success"):
            continue
        used += 1
        phase_names = list(attrs.get("phase_names", phase_names))
        pred = predicted_actions(policy, norms, episode, net)
        rows = len(pred)
        phases = np.asarray(group[name]["control/phase"][:rows])
        dt = 1.0 / float(attrs.get("control_hz", 60.0))
        col = 0
        for robot in attrs["robot_order"]:
            model, dof = models[robot], models[robot].dof
            for i in range(rows):
                model.update(episode.q[i, col:col + dof])
                jac = model.frame_jacobian(frames[robot])[:3]
                t = totals.setdefault((robot, int(phases[i])), {"steps": 0, "expert": np.zeros(3),
                                                                "error": np.zeros(3)})
                t["steps"] += 1
                t["expert"] += jac @ episode.action[i, col:col + dof] * dt
                t["error"] += jac @ (pred[i, col:col + dof] - episode.action[i, col:col + dof]) * dt
            col += dof
    if not used:
        raise ValueError(f"no successful '{shape}' demonstration in {data}")
    table = []
    for (robot, phase), t in sorted(totals.items()):
        label = phase_names[phase] if 0 <= phase < len(phase_names) else str(phase)
        table.append({"robot": robot, "phase": label, "steps": t["steps"],
                      "expert_travel_mm": (t["expert"] / used * 1000).round(1).tolist(),
                      "error_mm": (t["error"] / used * 1000).round(1).tolist()})
    return {"policy": policy_path, "net": net, "shape": shape, "episodes": used, "per_episode": table}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a DPA-FTG checkpoint directory or policy name")
    ap.add_argument("--data", required=True, help="the demonstrations (an episode store)")
    ap.add_argument("--shape", default="square")
    ap.add_argument("--net", choices=("motion", "decoder"), default="motion")
    ap.add_argument("--cell", default=CELL)
    ap.add_argument("--json", type=Path, help="also write the table here")
    args = ap.parse_args()
    try:
        out = phase_travel(args.cell, args.policy, args.data, args.shape, args.net)
    except ValueError as exc:
        print(f"motion_drift: {exc}")
        return 2
    print(f"{args.policy} ({args.net}), {out['episodes']} {args.shape} demonstrations; mean per episode, x y z mm")
    for row in out["per_episode"]:
        print(f"  {row['robot']:<12} {row['phase']:<17} expert travel {row['expert_travel_mm']!s:<24} "
              f"predicted - expert {row['error_mm']}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
