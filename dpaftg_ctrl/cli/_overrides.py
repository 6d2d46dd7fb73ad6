"""The ``--set KEY.PATH=VALUE`` option of the commands that read a cell or a policy config
(``dpaftg_ctrl.config.overrides`` applies and validates them)."""

from __future__ import annotations

import argparse

__all__ = ["add_set_argument"]


def add_set_argument(p: argparse.ArgumentParser, target: str = "the cell file") -> None:
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY.PATH=VALUE",
                   help=f"override one value of {target} (repeatable; e.g. safety.force_limit=30, "
                        "robots.chisel_arm.initial_q=[0,0.7,0,-1.3,0,1.1,0]), validated like the file")
