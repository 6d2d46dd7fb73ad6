"""``dpaftg export lerobot STORE --out DIR`` and ``dpaftg import lerobot DIR --out STORE`` (docs/lerobot.md)."""

from __future__ import annotations

import argparse
import json
import sys


def _export_lerobot(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.interop.lerobot import export_lerobot

    try:
        report = export_lerobot(args.store, args.out, task=args.task, vcodec=args.vcodec, crf=args.crf,
                                overwrite=args.overwrite)
    except (ValueError, FileExistsError, FileNotFoundError, RuntimeError) as exc:
        print(f"dpaftg export lerobot: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report.to_dict(), indent=2))
    return 0


def _import_lerobot(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.interop.lerobot import import_lerobot

    try:
        names = import_lerobot(args.dataset, args.out, mode="w" if args.overwrite else "a")
    except (ValueError, FileNotFoundError, RuntimeError, KeyError) as exc:
        print(f"dpaftg import lerobot: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"store": args.out, "episodes": names}, indent=2))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.cli import command_group

    fmt = command_group(sub, "export", "write recorded episodes in another tool's format")
    q = fmt.add_parser("lerobot", help="a LeRobot v3.0 dataset (parquet frames, mp4 videos, meta/)")
    q.add_argument("store", metavar="STORE", help="episode store (zarr directory)")
    q.add_argument("--out", required=True, metavar="DIR", help="dataset directory to write")
    q.add_argument("--task", help="the task string of every episode")
    q.add_argument("--vcodec", choices=["h264", "av1"], default="h264", help="video codec (default: h264)")
    q.add_argument("--crf", type=int, default=18, help="encoder quality: lower is better (default: 18)")
    q.add_argument("--overwrite", action="store_true", help="write into a non-empty DIR")
    q.set_defaults(func=_export_lerobot)
    fmt = command_group(sub, "import", "read demonstrations from elsewhere into an episode store")
    q = fmt.add_parser("lerobot", help="a LeRobot v3.x dataset directory")
    q.add_argument("dataset", metavar="DIR")
    q.add_argument("--out", required=True, metavar="STORE", help="episode store to append to (created if missing)")
    q.add_argument("--overwrite", action="store_true", help="replace the store instead of appending")
    q.set_defaults(func=_import_lerobot)
