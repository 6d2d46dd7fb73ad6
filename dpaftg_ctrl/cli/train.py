"""``dpaftg train``: train a learned policy from recorded demonstrations (DPA-FTG: VQ-VAE, planner, motion).

The trainer lives with the policies; it is reached by name, so importing the CLI imports no policy code.
"""

from __future__ import annotations

import argparse

TRAINER = "dpaftg_ctrl.policies.training.cli"
# the baselines' trainer, for a policy YAML whose ``policy`` key names one of them
BASELINE_TRAINER = "dpaftg_ctrl.policies.baselines.cli"
BASELINES = ("dp", "dp_force", "rdp", "bc")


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


def _run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.refs import resolve

    trainer = BASELINE_TRAINER if _policy_key(args.config, args.overrides) in BASELINES else TRAINER
    return int(resolve(f"{trainer}:run")(args))


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.refs import resolve

    p = sub.add_parser("train", help="train a policy on demonstrations (DPA-FTG; the baselines dp, dp_force, rdp, bc)")
    resolve(f"{TRAINER}:add_arguments")(p)
    p.set_defaults(func=_run)
