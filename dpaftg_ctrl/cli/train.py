"""``dpaftg train``: train a learned policy from recorded demonstrations (DPA-FTG: VQ-VAE, planner, motion).

The trainer lives with the policies: the policy table (``dpaftg_ctrl.policy_registry``) names it for each
policy, by reference, so importing the CLI imports no policy code. A policy YAML's ``policy`` key picks the
row; the arguments are DPA-FTG's trainer's, shared by every trainer.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from dpaftg_ctrl.policy_registry import policy_names, policy_spec
from dpaftg_ctrl.refs import Ref

ARGUMENTS = "dpaftg_ctrl.policies.training.cli:add_arguments"
DEFAULT_POLICY = "dpaftg"  # a YAML that names no trainable policy goes to its trainer, which reports the fault


def _policy_key(path: str, overrides: list[str] | None = None) -> object:
    """The YAML's top-level ``policy`` value, or the last ``--set policy=...`` (None when unreadable: the
    trainer then reports the fault)."""
    import yaml

    for item in reversed(overrides or []):
        key, sep, value = item.partition("=")
        if sep and key.strip() == "policy":
            return value.strip()
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except (OSError, yaml.YAMLError):
        return None
    return data.get("policy") if isinstance(data, dict) else None


def trainer_of(name: object) -> Ref | Callable[..., Any]:
    """The trainer for a YAML's ``policy`` value: its table row's (built-in or entry point), the default
    policy's where it names no policy with a trainer."""
    try:
        spec = policy_spec(name) if isinstance(name, str) else None
    except KeyError:
        spec = None
    if spec is None or spec.trainer is None:
        spec = policy_spec(DEFAULT_POLICY)
    assert spec.trainer is not None
    return spec.trainer


def _run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.refs import resolve

    return int(resolve(trainer_of(_policy_key(args.config, args.overrides)))(args))


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.refs import resolve

    baselines = ", ".join(policy_names("baseline"))
    p = sub.add_parser("train", help=f"train a policy on demonstrations (DPA-FTG; the baselines {baselines})")
    resolve(ARGUMENTS)(p)
    p.set_defaults(func=_run)
