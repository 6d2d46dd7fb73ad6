"""How far each skill window advances the chisel along its shaft, the expert's beside the decoder's and pi_motion's.

    .venv/bin/python tools/shaft_advance.py --policy policies/shipped/dpaftg --data DEMOS.zarr --shape square

Teacher-forced as in ``tools/motion_drift.py`` (every plan window its own VQ code, the demonstration's measured
F, q, qdot). The windows kept are the chiseling ones where the tool stays on one edge (its travel across the
shaft under ``--lateral-mm``): there the expert's command is the insertion (a slow advance along the shaft,
with its step back at full depth) under the 12 Hz stroke. For each window the tip's travel along the shaft's
horizontal direction, J(q) a dt summed; per net: the mean on the windows where the expert advances, its
correlation with the expert's, and the mean absolute error. A decoder that holds the insertion in its codes
correlates; one that reproduces only the stroke does not (docs/learning.md, sixth round).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import zarr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from motion_drift import CELL, predicted_actions

from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.policies.data.episodes import load_episodes
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policy_registry import load_policy
from dpaftg_ctrl.robot_model import RobotModel

ADVANCING_MM = 0.5  # a window where the expert's tip moves this far forward along the shaft is "advancing"


def window_advances(cell_path: str, policy_path: str, data: str, shape: str, *, nets: list[str],
                    lateral_mm: float = 4.0) -> dict[str, np.ndarray]:
    """Per kept window, the travel along the shaft in mm: {"expert": (W,), net: (W,) ...}."""
    cfg = load_cell_config(cell_path)
    policy = load_policy(policy_path, cfg)
    norms = NormalizerSet.from_dict(policy.meta["normalizers"])
    horizon = policy.cfg.data.horizon
    arm = cfg.force_sensors[0].robot  # the chisel arm carries the F/T sensor
    rc = next(r for r in cfg.robots if r.name == arm)
    model = RobotModel(rc.base_pose.matrix(), rc.model)
    spec, episodes = load_episodes(data, with_images=False)
    order = list(spec.robot_order)
    col = sum(spec.dofs[:order.index(arm)])
    dofs = slice(col, col + model.dof)
    group = zarr.open_group(data, mode="r")
    out: dict[str, list[float]] = {n: [] for n in ["expert", *nets]}
    for name, episode in zip(sorted(group.group_keys()), episodes, strict=True):
        attrs = group[name].attrs
        if attrs.get("shape") != shape or not attrs.get("metrics", {}).get("success"):
            continue
        chiseling = list(attrs["phase_names"]).index("chiseling")
        preds = {n: predicted_actions(policy, norms, episode, n)[:, dofs] for n in nets}
        rows = len(preds[nets[0]])
        phases = np.asarray(group[name]["control/phase"][:rows])
        dt = 1.0 / float(attrs.get("control_hz", 60.0))
        for start in range(0, rows - horizon + 1, horizon):
            steps = range(start, start + horizon)
            if not np.all(phases[start:start + horizon] == chiseling):
                continue
            travel = dict.fromkeys(out, 0.0)
            lateral = 0.0
            for i in steps:
                model.update(episode.q[i, dofs])
                jac = model.frame_jacobian(rc.tool_frame)[:3]
                shaft = model.frame_rotation(rc.tool_frame)[:, 2].copy()
                shaft[2] = 0.0
                shaft /= np.linalg.norm(shaft)
                v = jac @ episode.action[i, dofs]
                travel["expert"] += float(shaft @ v) * dt
                lateral += float(np.linalg.norm(v - shaft * (shaft @ v))) * dt
                for n in nets:
                    travel[n] += float(shaft @ (jac @ preds[n][i])) * dt
            if lateral * 1000.0 > lateral_mm:  # a move to the next edge, not the insertion
                continue
            for n, value in travel.items():
                out[n].append(value * 1000.0)
    if not out["expert"]:
        raise ValueError(f"no chiseling window of a successful '{shape}' demonstration in {data}")
    return {n: np.asarray(v) for n, v in out.items()}


def summary(adv: dict[str, np.ndarray]) -> dict[str, Any]:
    expert = adv["expert"]
    forward = expert > ADVANCING_MM
    rows: dict[str, Any] = {"windows": len(expert), "advancing": int(forward.sum())}
    for n, v in adv.items():
        row = {"mean_mm": round(float(v.mean()), 3), "advancing_mean_mm": round(float(v[forward].mean()), 3)}
        if n != "expert":
            row["correlation"] = round(float(np.corrcoef(expert, v)[0, 1]), 3)
            row["mean_abs_error_mm"] = round(float(np.abs(v - expert).mean()), 3)
        rows[n] = row
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a DPA-FTG checkpoint directory or policy name")
    ap.add_argument("--data", required=True, help="the demonstrations (an episode store)")
    ap.add_argument("--shape", default="square")
    ap.add_argument("--lateral-mm", type=float, default=4.0, help="windows travelling more across the shaft "
                    "are moves between edges, left out")
    ap.add_argument("--cell", default=CELL)
    ap.add_argument("--json", type=Path, help="also write the summary here")
    args = ap.parse_args()
    try:
        out = summary(window_advances(args.cell, args.policy, args.data, args.shape, nets=["decoder", "motion"],
                                      lateral_mm=args.lateral_mm))
    except ValueError as exc:
        print(f"shaft_advance: {exc}")
        return 2
    print(f"{args.policy}, {args.shape}: {out['windows']} chiseling windows on one edge, {out['advancing']} where "
          f"the expert advances > {ADVANCING_MM} mm; travel along the shaft per window, mm")
    for n in ("expert", "decoder", "motion"):
        row = out[n]
        extra = (f"  correlation {row['correlation']:+.2f}  mean |error| {row['mean_abs_error_mm']:.2f}"
                 if n != "expert" else "")
        print(f"  {n:<8} mean {row['mean_mm']:+.2f}  advancing windows {row['advancing_mean_mm']:+.2f}{extra}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
