"""``dpaftg version``, ``dpaftg check-config PATH``, ``dpaftg config-schema``."""

from __future__ import annotations

import argparse
import json
import sys

from dpaftg_ctrl.config.overrides import add_set_argument


def _version(args: argparse.Namespace) -> int:
    from dpaftg_ctrl import __version__

    print(__version__)
    return 0


def _check_config(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config import ConfigError, load_cell_config

    status = 0
    for path in args.paths:
        try:
            cfg = load_cell_config(path, overrides=args.overrides)
        except ConfigError as exc:
            for fault in exc.faults:
                print(fault, file=sys.stderr)
            status = 2
            continue
        if not args.quiet:
            from dpaftg_ctrl.config.devices import DEVICE_SECTIONS

            kinds = ", ".join(f"{len(getattr(cfg, s))} {s}" for s in DEVICE_SECTIONS)
            print(f"{path}: ok: cell '{cfg.name}', {kinds}, control {cfg.rates.control_hz:g} Hz, "
                  f"planner {cfg.rates.planner_hz:g} Hz")
            from dpaftg_ctrl.robot_model import urdf_path

            for model in dict.fromkeys(r.model for r in cfg.robots):
                print(f"{path}: model '{model}': {urdf_path(model)}")
            if cfg.bus.allow_insecure:
                print(f"{path}: warning: bus.allow_insecure is set: listening beyond loopback without TLS",
                      file=sys.stderr)
    return status


def _schema(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config import cell_schema

    text = json.dumps(cell_schema(), indent=2)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    else:
        print(text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("version", help="print the package version")
    p.set_defaults(func=_version)
    p = sub.add_parser("check-config", help="validate cell config files (exit 2 with PATH:LINE: key: reason)")
    p.add_argument("paths", nargs="+", metavar="PATH")
    p.add_argument("-q", "--quiet", action="store_true", help="print faults only")
    add_set_argument(p, "each file")
    p.set_defaults(func=_check_config)
    p = sub.add_parser("config-schema", help="print the JSON Schema of the cell config (for editors)")
    p.add_argument("--out", help="write to this file instead of stdout")
    p.set_defaults(func=_schema)
