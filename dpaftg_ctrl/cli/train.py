"""``dpaftg train``: train a learned policy from recorded demonstrations (DPA-FTG: VQ-VAE, planner, motion).

The trainer lives with the policies; it is reached by name, so importing the CLI imports no policy code.
"""

from __future__ import annotations

import argparse

TRAINER = "dpaftg_ctrl.policies.training.cli"


def _run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.registry import _resolve

    return int(_resolve(f"{TRAINER}:run")(args))


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.registry import _resolve

    p = sub.add_parser("train", help="train DPA-FTG (VQ-VAE, task planner, motion policy) on demonstrations")
    _resolve(f"{TRAINER}:add_arguments")(p)
    p.set_defaults(func=_run)
