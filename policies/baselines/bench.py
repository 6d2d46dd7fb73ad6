"""``dpaftg bench baselines``: plan and act cost of DP-Vanilla, DP with force, RDP and BC on this machine.

The networks are built at the default configs' sizes for the given cell (robots, dofs, force sensors,
grippers, cameras at the image size) with random weights, which does not change the cost; timings go through
each policy's ``plan`` / ``act`` exactly as the runtime calls them (DDIM at the config's steps).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

__all__ = ["bench_baselines", "build_untrained", "train_step_seconds"]


def _spec(cell: Any, cameras: tuple[str, ...] | None) -> Any:
    from dpaftg_ctrl.policies.data.episodes import DatasetSpec
    from dpaftg_ctrl.robot_model import RobotModel

    cams = cameras or tuple(c.name for c in cell.cameras)
    return DatasetSpec(tuple(r.name for r in cell.robots), tuple(RobotModel(name=r.model).dof for r in cell.robots),
                       tuple(s.name for s in cell.force_sensors), tuple(g.name for g in cell.grippers),
                       tuple(cams), cell.rates.control_hz, cell.rates.planner_hz)


def build_untrained(name: str, cell: Any) -> Any:
    """A baseline policy at its default config with random weights and identity normalisers."""
    from dpaftg_ctrl.policies.baselines.bc import BcNet, BcPolicy
    from dpaftg_ctrl.policies.baselines.config import config_model
    from dpaftg_ctrl.policies.baselines.diffusion_policy import ChunkDiffusionModel, DiffusionPolicy
    from dpaftg_ctrl.policies.baselines.rdp import RdpModel, RdpPolicy
    from dpaftg_ctrl.policies.baselines.train import STAGES_OF
    from dpaftg_ctrl.policies.data.normalizer import Normalizer, NormalizerSet

    cfg = config_model(name)(policy=name)
    spec = _spec(cell, cfg.data.cameras)
    dims = {"action": spec.action_dim, "gripper": spec.gripper_dim, "wrench": spec.wrench_dim,
            "q": spec.action_dim, "qd": spec.action_dim}
    if name == "rdp":
        dims["latent"] = cfg.tokenizer.latent_dim
    norms = NormalizerSet({k: Normalizer.identity(d) for k, d in dims.items()})
    meta = {"stages_done": list(STAGES_OF[name])}
    if name in ("dp", "dp_force"):
        return DiffusionPolicy(ChunkDiffusionModel(cfg, spec).eval(), norms, meta, cell=cell)
    if name == "rdp":
        return RdpPolicy(RdpModel(cfg, spec).eval(), norms, meta, cell=cell)
    return BcPolicy(BcNet(cfg, spec).eval(), norms, meta, cell=cell)


def _observations(policy: Any, rng: np.random.Generator) -> tuple[Any, Any]:
    from dpaftg_ctrl.types import FastObservation, Frame, GripperState, Intrinsics, JointState, SlowObservation, Wrench

    spec, req = policy.spec, policy.requirements
    h, w = req.image_size or (96, 96)
    intr = Intrinsics(w, h, 80.0, 80.0, w / 2, h / 2)
    t_h = max(1, req.history_steps)
    images = {c: [Frame(1.0, rng.integers(0, 255, (h, w, 3), dtype=np.uint8), intr)] for c in spec.camera_order}
    slow = SlowObservation(1.0, images, {r: rng.normal(size=(t_h, d)) * 0.1
                                         for r, d in zip(spec.robot_order, spec.dofs, strict=True)},
                           {s: rng.normal(size=(t_h, 6)) for s in spec.force_sensor_order}, np.zeros(t_h))
    fast = FastObservation(1.0, {r: JointState(1.0, rng.normal(size=d) * 0.1, np.zeros(d))
                                 for r, d in zip(spec.robot_order, spec.dofs, strict=True)},
                           {s: Wrench(1.0, rng.normal(size=3), rng.normal(size=3)) for s in spec.force_sensor_order},
                           {g: GripperState(1.0, 0.04) for g in spec.gripper_order})
    return slow, fast


def _stats(samples: list[float], scale: float) -> dict[str, float]:
    arr = np.asarray(samples) * scale
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99)), "n": len(samples)}


def bench_baselines(cell_path: str, *, plans: int = 20, ticks: int = 2000, names: tuple[str, ...] | None = None
                    ) -> dict[str, Any]:
    from dpaftg_ctrl.config import load_cell_config

    cell = load_cell_config(cell_path)
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {"cell": cell.name, "torch": torch.__version__, "threads": torch.get_num_threads(),
                           "policies": {}}
    for name in names or ("dp", "dp_force", "rdp", "bc"):
        policy = build_untrained(name, cell)
        slow, fast = _observations(policy, rng)
        plan = policy.plan(slow)  # warm-up
        plan_s = []
        for _ in range(plans):
            t = time.perf_counter()
            plan = policy.plan(slow)
            plan_s.append(time.perf_counter() - t)
        act_s = []
        for _ in range(ticks):
            t = time.perf_counter()
            policy.act(plan, fast)
            act_s.append(time.perf_counter() - t)
        req = policy.requirements
        out["policies"][name] = {"plan_ms": _stats(plan_s, 1e3), "act_us": _stats(act_s, 1e6),
                                 "act_hz": req.act_hz or cell.rates.control_hz, "cameras": list(req.cameras),
                                 "payload_shape": list(np.shape(plan.payload)) if plan.payload is not None else [],
                                 "parameters": sum(p.numel() for p in getattr(policy, "model", getattr(
                                     policy, "net", None)).parameters())}
    return out


def train_step_seconds(name: str, cell_path: str, *, steps: int = 3) -> dict[str, Any]:
    """Median wall time of one optimiser step at the default config's batch size and sizes (random data), and
    the batch size: an epoch of N samples costs about N / batch steps."""
    import torch.nn.functional as F

    from dpaftg_ctrl.config import load_cell_config
    from dpaftg_ctrl.policies.baselines.config import config_model
    from dpaftg_ctrl.policies.baselines.train import build_model

    cell = load_cell_config(cell_path)
    cfg = config_model(name)(policy=name)
    spec = _spec(cell, cfg.data.cameras)
    model = build_model(cfg, spec).train()
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    c, (h, w) = len(spec.camera_order), cfg.data.image_size
    out_dim = spec.action_dim + spec.gripper_dim
    b = cfg.train.batch_size if name == "bc" else cfg.diffusion.train.batch_size
    images = torch.randint(0, 255, (b, c, 3, h, w), dtype=torch.uint8)
    t_h = getattr(cfg.data, "history_steps", 1)
    force, q = torch.randn(b, t_h, spec.wrench_dim), torch.randn(b, t_h, spec.action_dim)

    def step() -> torch.Tensor:
        if name == "bc":
            feats = model.features(images) if c else torch.zeros((b, 0))
            return F.mse_loss(model(feats, torch.randn(b, model.fast_dim)), torch.randn(b, out_dim))
        planner = model.planner
        cond = planner.condition(images if c else None, force, q)
        length, dim = planner.cfg.latent_horizon, planner.latent_dim
        return planner.loss(cond, torch.randn(b, length, dim))

    times = []
    for _ in range(steps + 1):
        t = time.perf_counter()
        loss = step()
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    return {"policy": name, "batch": b, "cameras": c, "image_size": [h, w], "step_s": float(np.median(times[1:]))}
