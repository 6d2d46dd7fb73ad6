"""The body of ``dpaftg train`` (the core CLI module resolves this by name and calls ``run(args)``)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from dpaftg_ctrl.config.overrides import add_set_argument

__all__ = ["add_arguments", "copy_start", "open_log", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="policy YAML, e.g. configs/policies/dpaftg.yaml")
    p.add_argument("--data", required=True, help="episode store (zarr directory) of demonstrations")
    p.add_argument("--out", required=True, help="checkpoint directory to write")
    p.add_argument("--stage", choices=("vqvae", "planner", "motion"), action="append",
                   help="train only this stage (repeatable); default: all three in order")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--from", dest="start_from", metavar="DIR",
                   help="start from the trained checkpoint in DIR, copied into --out (which must hold none); "
                        "with --stage: retrain that stage only, the others kept weight for weight (an "
                        "ablation of the full method: --stage motion --set ablation.no_force=true)")
    p.add_argument("--reinit", action="store_true",
                   help="with --stage: the named stages start from their own initialisation instead of the "
                        "stored weights (a named planner otherwise continues from the stored one when its "
                        "shapes allow; pi_motion always starts afresh)")
    p.add_argument("--device", help="override the config's device (cpu, cuda, cuda:1)")
    p.add_argument("--seed", type=int, help="override the config's seed")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--log", choices=("tensorboard",), action="append", default=[],
                   help="also write training logs: tensorboard = event files in OUT/tensorboard/ (losses, "
                        "validation, codebook usage and perplexity; the 'tensorboard' extra)")
    add_set_argument(p, "the policy YAML")


# copied before config.json, whose presence marks a whole copy
START_FILES = ("model.safetensors", "history.json")


def copy_start(source: str, out: str, stages: list[str] | None) -> str | None:
    """Copy the checkpoint ``source`` into ``out`` for ``--from``; the reason it cannot, or None."""
    import shutil
    from pathlib import Path

    src, dst = Path(source), Path(out)
    if not stages:
        return "--from needs --stage: the stages to train again on the copied checkpoint"
    if not (src / "config.json").is_file() or not (src / "model.safetensors").is_file():
        return f"--from {src}: no checkpoint there (config.json and model.safetensors)"
    if (dst / "config.json").exists():
        if (dst / "config.json").read_bytes() == (src / "config.json").read_bytes():
            return None  # copied before, by an interrupted run of the same command: train on it
        return f"--out {dst} already holds a checkpoint; --from writes a new directory"
    dst.mkdir(parents=True, exist_ok=True)
    for name in START_FILES:
        if (src / name).is_file():
            shutil.copy2(src / name, dst / name)
    shutil.copy2(src / "config.json", dst / "config.json")
    return None


def open_log(args: argparse.Namespace) -> Any:
    """The training log ``--log`` asks for (None without one): TensorBoard files in OUT/tensorboard/."""
    if "tensorboard" not in (getattr(args, "log", None) or []):
        return None
    from pathlib import Path

    from dpaftg_ctrl.policies.training.logs import TensorBoardLog

    return TensorBoardLog(Path(args.out) / "tensorboard")


def run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config.errors import ConfigError
    from dpaftg_ctrl.policies.config import load_policy_config
    from dpaftg_ctrl.policies.training.pipeline import run_training
    from dpaftg_ctrl.policies.training.stages import STAGES

    try:
        cfg = load_policy_config(args.config, args.overrides)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.seed is not None:
        cfg = cfg.model_copy(update={"seed": args.seed})
    if getattr(args, "start_from", None):
        from dpaftg_ctrl.recording import EpisodeStore

        try:  # the demonstrations first: a refused run copies nothing into --out
            EpisodeStore(args.data, mode="r")
        except (FileNotFoundError, ValueError) as exc:
            print(f"dpaftg train: {exc}", file=sys.stderr)
            return 2
        problem = copy_start(args.start_from, args.out, args.stage)
        if problem:
            print(f"dpaftg train: {problem}", file=sys.stderr)
            return 2
    start = time.monotonic()
    try:
        log = open_log(args)
    except ImportError as exc:
        print(f"dpaftg train: {exc}", file=sys.stderr)
        return 2
    try:
        meta = run_training(cfg, args.data, args.out, stages=tuple(args.stage or STAGES), resume=args.resume,
                            device=args.device, progress=not args.no_progress, log=log, reinit=args.reinit)
    except (ValueError, FileNotFoundError) as exc:
        print(f"dpaftg train: {exc}", file=sys.stderr)
        return 2
    finally:
        if log is not None:
            log.close()
    summary = {"out": str(args.out), "stages_done": meta["stages_done"], "minutes": (time.monotonic() - start) / 60,
               "stage_info": {k: {kk: vv for kk, vv in v.items() if kk != "codebook_usage_val"}
                              for k, v in meta["stage_info"].items()}}
    usage = meta["stage_info"].get("vqvae", {}).get("codebook_usage")
    if usage:
        summary["stage_info"]["vqvae"]["codebook_usage"] = {k: usage[k] for k in ("used", "size", "used_fraction",
                                                                                  "perplexity")}
    print(json.dumps(summary, indent=1))
    return 0
