"""``dpaftg bench policy``: pi_motion per-tick time and planner latency (DDPM-100, DDIM) on this machine.

The networks are built at the default config's sizes for the given cell (dimensions from the cell config:
robots, dofs, force sensors, grippers, cameras at the policy's image size); weights are random, which does
not change the cost. Timings go through ``DpaftgPolicy.plan`` / ``act`` exactly as the runtime calls them.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["bench_policy", "build_untrained_policy"]


def build_untrained_policy(cell: Any, cfg: Any = None) -> Any:
    from dpaftg_ctrl.policies.config import DpaftgConfig
    from dpaftg_ctrl.policies.data.episodes import DatasetSpec
    from dpaftg_ctrl.policies.data.normalizer import Normalizer, NormalizerSet
    from dpaftg_ctrl.policies.dpaftg import DpaftgPolicy
    from dpaftg_ctrl.policies.model import DpaftgModel
    from dpaftg_ctrl.robot_model import RobotModel

    cfg = cfg or DpaftgConfig()
    cams = cfg.data.cameras or tuple(c.name for c in cell.cameras)
    spec = DatasetSpec(tuple(r.name for r in cell.robots), tuple(RobotModel(name=r.model).dof for r in cell.robots),
                       tuple(s.name for s in cell.force_sensors), tuple(g.name for g in cell.grippers),
                       tuple(cams), cell.rates.control_hz, cell.rates.planner_hz)
    model = DpaftgModel(cfg.model_copy(update={"planner": cfg.planner.model_copy(
        update={"image_encoder_weights": None})}), spec).eval()
    dims = {"action": spec.action_dim, "gripper": spec.gripper_dim, "wrench": spec.wrench_dim,
            "q": spec.action_dim, "qd": spec.action_dim, "latent": cfg.vqvae.latent_dim}
    norms = NormalizerSet({k: Normalizer.identity(d) for k, d in dims.items()})
    meta = {"stages_done": ["vqvae", "planner", "motion"]}
    return DpaftgPolicy(model, norms, meta, cell=cell)


def _observations(policy: Any, cell: Any, rng: np.random.Generator) -> tuple[Any, Any]:
    from dpaftg_ctrl.types import (
        FastObservation,
        Frame,
        GripperState,
        Intrinsics,
        JointState,
        SlowObservation,
        Wrench,
    )

    spec, t_h = policy.spec, policy.cfg.data.history_steps
    h, w = policy.cfg.data.image_size
    intr = Intrinsics(w, h, 80.0, 80.0, w / 2, h / 2)
    images = {c: [Frame(0.0, rng.integers(0, 255, (h, w, 3), dtype=np.uint8), intr)] for c in spec.camera_order}
    slow = SlowObservation(0.0, images, {r: rng.normal(size=(t_h, d)) for r, d in zip(spec.robot_order, spec.dofs,
                                                                                        strict=True)},
                           {s: rng.normal(size=(t_h, 6)) for s in spec.force_sensor_order}, np.zeros(t_h))
    fast = FastObservation(0.0, {r: JointState(0.0, rng.normal(size=d) * 0.1, rng.normal(size=d) * 0.1)
                                 for r, d in zip(spec.robot_order, spec.dofs, strict=True)},
                           {s: Wrench(0.0, rng.normal(size=3), rng.normal(size=3)) for s in spec.force_sensor_order},
                           {g.name: GripperState(0.0, 0.04) for g in cell.grippers})
    return slow, fast


def _stats(samples: list[float], scale: float) -> dict[str, float]:
    arr = np.asarray(samples) * scale
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99)), "n": len(samples)}


def bench_policy(cell_path: str | Path = "configs/cells/sim_pair.yaml", *, ticks: int = 5000, plans: int = 30,
                 ddpm_plans: int = 8, ddim_steps: int | None = None, planner_threads: int | None = None,
                 config: str | Path | None = None) -> dict[str, Any]:
    from dpaftg_ctrl.config import load_cell_config
    from dpaftg_ctrl.policies.config import load_policy_config
    from dpaftg_ctrl.policy import Plan

    cell = load_cell_config(cell_path)
    cfg = load_policy_config(config) if config else None
    policy = build_untrained_policy(cell, cfg)
    if ddim_steps:
        policy.ddim_steps = ddim_steps
    rng = np.random.default_rng(0)
    slow, fast = _observations(policy, cell, rng)
    threads_before = torch.get_num_threads()

    # pi_motion: one act() per tick, a new plan every ticks_per_plan ticks (the plan-switch cost included)
    torch.set_num_threads(1)
    per_plan = cell.rates.ticks_per_plan
    latents = [policy.snap(rng.normal(size=policy.model.vqvae.latent_dim))[0] for _ in range(8)]
    plans_ = [Plan(float(i), latents[i % 8]) for i in range(ticks // per_plan + 1)]
    for i in range(200):
        policy.act(plans_[i // per_plan], fast)
    tick: list[float] = []
    for i in range(ticks):
        p = plans_[i // per_plan]
        t0 = time.perf_counter_ns()
        policy.act(p, fast)
        tick.append(time.perf_counter_ns() - t0)

    # planner: encoder once per plan, then the denoising steps
    torch.set_num_threads(planner_threads or threads_before)
    out: dict[str, Any] = {"motion_tick_us": _stats(tick, 1e-3)}

    def plan_times(sampler: str, n: int) -> list[float]:
        policy.sampler = sampler
        policy.plan(slow)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            policy.plan(slow)
            times.append(time.perf_counter() - t0)
        return times

    ddpm = _stats(plan_times("ddpm", ddpm_plans), 1e3)
    ddim = _stats(plan_times("ddim", plans), 1e3)
    planner = policy.model.planner
    with torch.inference_mode():
        images = torch.zeros((1, len(policy.spec.camera_order), 3, *policy.cfg.data.image_size), dtype=torch.uint8)
        enc = []
        for _ in range(max(5, plans // 3)):
            t0 = time.perf_counter()
            planner.encoder.image_features(images) if policy.spec.camera_order else None
            enc.append(time.perf_counter() - t0)
        cond = torch.zeros((1, planner.encoder.out_dim))
        x = torch.zeros((1, policy.cfg.planner.latent_horizon, policy.model.vqvae.latent_dim))
        step = torch.zeros(1, dtype=torch.long)
        den = []
        for _ in range(200):
            t0 = time.perf_counter()
            planner.unet(x, step, cond)
            den.append(time.perf_counter() - t0)
    torch.set_num_threads(threads_before)
    out["planner_ms"] = {"ddpm100": {**ddpm, "steps": policy.cfg.planner.train_steps},
                         "ddim": {**ddim, "steps": policy.ddim_steps},
                         "image_encoder": _stats(enc, 1e3), "denoise_step": _stats(den, 1e3)}
    out["setup"] = {"cell": cell.name, "cameras": list(policy.spec.camera_order),
                    "image_size": list(policy.cfg.data.image_size), "image_encoder": policy.cfg.planner.image_encoder,
                    "action_dim": policy.model.dims.action_dim, "latent_dim": policy.model.vqvae.latent_dim,
                    "hidden": policy.cfg.vqvae.hidden_dim, "latent_horizon": policy.cfg.planner.latent_horizon,
                    "torch_threads": {"motion": 1, "planner": planner_threads or threads_before},
                    "torch": torch.__version__}
    return out
