"""The body of ``dpaftg train`` for a baseline's policy YAML (``policy: dp | dp_force | rdp | bc``)."""

from __future__ import annotations

import argparse
import json
import sys
import time

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config.errors import ConfigError
    from dpaftg_ctrl.policies.baselines.config import load_baseline_config
    from dpaftg_ctrl.policies.baselines.train import train_baseline
    from dpaftg_ctrl.policies.training.cli import open_log

    try:
        cfg = load_baseline_config(args.config, getattr(args, "overrides", ()))
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    if getattr(args, "stage", None):
        print(f"dpaftg train: --stage names DPA-FTG stages; '{cfg.policy}' trains all its stages in order "
              "(use --resume to continue)", file=sys.stderr)
        return 2
    if getattr(args, "start_from", None):
        print(f"dpaftg train: --from starts DPA-FTG stages from a trained checkpoint; '{cfg.policy}' trains "
              "from scratch (use --resume to continue)", file=sys.stderr)
        return 2
    if args.seed is not None:
        cfg = cfg.model_copy(update={"seed": args.seed})
    start = time.monotonic()
    try:
        log = open_log(args)
    except ImportError as exc:
        print(f"dpaftg train: {exc}", file=sys.stderr)
        return 2
    try:
        meta = train_baseline(cfg, args.data, args.out, resume=args.resume, device=args.device,
                              progress=not args.no_progress, log=log)
    except (ValueError, FileNotFoundError) as exc:
        print(f"dpaftg train: {exc}", file=sys.stderr)
        return 2
    finally:
        if log is not None:
            log.close()
    print(json.dumps({"out": str(args.out), "policy": cfg.policy, "stages_done": meta["stages_done"],
                      "minutes": (time.monotonic() - start) / 60, "stage_info": meta["stage_info"]}, indent=1))
    return 0
