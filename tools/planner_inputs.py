"""Which inputs a trained DPA-FTG planner reads: its denoising loss and snapped-code accuracy on demonstrations'
contexts with each input as recorded, permuted across the samples, or (images) zeroed.

    .venv/bin/python tools/planner_inputs.py --policy policies/shipped/dpaftg --data clean.zarr [--episodes 10]

An input whose permutation leaves the loss where it was is one the planner does not use. docs/learning.md
item 47 was read with it. Undisturbed, successful demonstrations only.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from dpaftg_ctrl.policies.checkpoint import read_checkpoint
from dpaftg_ctrl.policies.config import DpaftgConfig
from dpaftg_ctrl.policies.data.episodes import load_episodes
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policies.model import DpaftgModel
from dpaftg_ctrl.policies.training.stages import StageData, _contexts, window_latents


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", required=True, help="a DPA-FTG checkpoint directory")
    ap.add_argument("--data", required=True, help="an episode store")
    ap.add_argument("--episodes", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cpu = torch.device("cpu")
    meta, tensors = read_checkpoint(args.policy, "dpaftg", cpu)
    cfg = DpaftgConfig.model_validate(meta["config"])
    spec, eps = load_episodes(args.data, cameras=cfg.data.cameras, image_size=cfg.data.image_size,
                              successful_only=True)
    eps = [e for e in eps if not e.disturbed][:args.episodes]
    model = DpaftgModel(cfg, spec)
    model.load_state_dict(tensors)
    model.eval()
    planner = model.planner
    if planner is None:
        raise SystemExit("this checkpoint has no planner (a fixed-skill ablation)")
    norms = NormalizerSet.from_dict(meta["normalizers"])
    ctx = _contexts(StageData(spec, eps, [], norms), cfg, eps)
    latents, ids = window_latents(model, eps, norms, ctx.target_starts, ctx.episode, device=cpu)
    target = norms["latent"].torch_normalize(latents.double()).float()
    n = len(ctx)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(0))
    variants = {"as recorded": (ctx.images, ctx.force_hist, ctx.q_hist),
                "images permuted": (ctx.images[perm], ctx.force_hist, ctx.q_hist),
                "images zeroed": (torch.zeros_like(ctx.images), ctx.force_hist, ctx.q_hist),
                "force history permuted": (ctx.images, ctx.force_hist[perm], ctx.q_hist),
                "joint history permuted": (ctx.images, ctx.force_hist, ctx.q_hist[perm])}
    print(f"{n} planner contexts of {len(eps)} demonstrations")
    with torch.no_grad():
        for name, (images, force, joints) in variants.items():
            gen = torch.Generator().manual_seed(1)
            loss, hits = 0.0, 0
            for s in range(0, n, 256):
                sl = slice(s, min(n, s + 256))
                cond = planner.condition(images[sl], force[sl], joints[sl])
                draws = [planner.loss(cond, target[sl], generator=gen).item() for _ in range(4)]
                loss += float(np.mean(draws)) * (sl.stop - sl.start)
                z = planner.sample(cond, sampler="ddim", steps=8, generator=gen)
                z = norms["latent"].torch_denormalize(z.double()).float()[:, 0]
                hits += int((model.vqvae.codebook.nearest(z) == ids[sl, 0]).sum())
            print(f"{name:24s} denoising loss {loss / n:.4f}  code accuracy {hits / n:.3f}")


if __name__ == "__main__":
    main()
