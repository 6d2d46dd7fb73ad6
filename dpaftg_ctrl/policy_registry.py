"""Policy registry: one table row per policy -- its name, family, loader, trainer and paper label.

Every list of policy names (the baselines of ``dpaftg train``, ``dpaftg reproduce``, ``dpaftg bench
baselines``) is derived from :data:`BUILTIN_POLICIES`, so adding a policy is one row here plus its own package
(docs/adding-a-policy.md). Code is named by reference (``dpaftg_ctrl.refs``) and imported only when used.
Third-party packages add policies through the entry-point group ``dpaftg.policies``: an entry point loads to
a :class:`PolicySpec`, or to a bare loader (a policy of family ``plugin`` without a trainer).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.errors import InputError
from dpaftg_ctrl.refs import Ref, resolve

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig
    from dpaftg_ctrl.policy import Policy

__all__ = ["BUILTIN_POLICIES", "POLICY_ENTRY_POINT_GROUP", "PolicyError", "PolicySpec", "load_policy",
           "policy_factory", "policy_names", "policy_spec", "policy_specs"]

POLICY_ENTRY_POINT_GROUP = "dpaftg.policies"


class PolicyError(InputError):
    """A policy that cannot be built: an unknown name, a directory that is no checkpoint, a checkpoint or an
    option its loader refuses (the loader's ``ValueError``, e.g. ``CheckpointError``, is the cause)."""


@dataclass(frozen=True)
class PolicySpec:
    """One policy. ``loader``: ``loader(cfg: CellConfig, checkpoint: Path | None, **options) -> Policy`` (a
    checkpoint directory's ``config.json`` names its policy); ``trainer``: the ``run(args)`` of ``dpaftg
    train`` for a policy YAML whose ``policy`` key is this name (None: not trained); ``family``: ``expert``,
    ``dpaftg`` or ``baseline`` (a plug-in may name its own); ``label``: its name in the paper's tables."""

    name: str
    family: str
    loader: Ref | Callable[..., Any]
    trainer: Ref | Callable[..., Any] | None = None
    label: str = ""
    description: str = ""


_BASELINE_TRAINER = "dpaftg_ctrl.policies.baselines.cli:run"
BUILTIN_POLICIES: tuple[PolicySpec, ...] = (
    PolicySpec("expert", "expert", "dpaftg_ctrl.policies.expert:make_expert", None, "Expert",
               "the scripted expert (demonstrations, reference times)"),
    PolicySpec("dpaftg", "dpaftg", "dpaftg_ctrl.policies.dpaftg:load_policy", "dpaftg_ctrl.policies.training.cli:run",
               "DPA-FTG", "DPA-FTG: VQ-VAE skill codebook, diffusion planner, GRU motion policy"),
    PolicySpec("dp", "baseline", "dpaftg_ctrl.policies.baselines.diffusion_policy:load_policy", _BASELINE_TRAINER,
               "DP-Vanilla", "Diffusion Policy on images and joints"),
    PolicySpec("dp_force", "baseline", "dpaftg_ctrl.policies.baselines.diffusion_policy:load_policy",
               _BASELINE_TRAINER, "DP w/ Force", "Diffusion Policy with the force history"),
    PolicySpec("rdp", "baseline", "dpaftg_ctrl.policies.baselines.rdp:load_policy", _BASELINE_TRAINER, "RDP",
               "Reactive Diffusion Policy: slow latent diffusion, fast force-reading decoder"),
    PolicySpec("bc", "baseline", "dpaftg_ctrl.policies.baselines.bc:load_policy", _BASELINE_TRAINER, "BC",
               "behaviour cloning at the control rate"),
)


def _entry_point_specs() -> list[PolicySpec]:
    specs = []
    for ep in entry_points(group=POLICY_ENTRY_POINT_GROUP):
        specs.append(PolicySpec(ep.name, "plugin", ep.value))
    return specs


def policy_specs() -> dict[str, PolicySpec]:
    """Every known policy by name: the built-ins, then the entry points (a built-in name is never replaced)."""
    out = {s.name: s for s in BUILTIN_POLICIES}
    for spec in _entry_point_specs():
        out.setdefault(spec.name, spec)
    return out


def policy_names(family: str | None = None) -> tuple[str, ...]:
    """The built-in policies' names in table order (``family``: only those of that family)."""
    return tuple(s.name for s in BUILTIN_POLICIES if family is None or s.family == family)


def policy_spec(name: str) -> PolicySpec:
    """The row of policy ``name``; an entry point that loads to a PolicySpec gives that spec. KeyError names
    the known policies."""
    specs = policy_specs()
    spec = specs.get(name)
    if spec is None:
        raise KeyError(f"unknown policy '{name}'; known: {sorted(specs)}")
    if spec.family == "plugin":  # an entry point: it may load to a full row of its own
        obj = resolve(spec.loader)
        if isinstance(obj, PolicySpec):
            return obj
    return spec


def policy_factory(name: str) -> Callable[..., Policy]:
    """The loader of policy ``name`` (imported now)."""
    spec = policy_spec(name)
    return resolve(spec.loader)


def load_policy(spec: str | Path, cfg: CellConfig | None, **options: Any) -> Policy:
    """Build a policy from a registered name (``expert``) or a checkpoint directory.

    A checkpoint directory holds ``config.json`` whose ``policy`` key names the registered loader; the
    loader reads its weights from the directory. Raises :class:`PolicyError` (a ``ValueError``) with the
    reason otherwise.
    """
    path = Path(spec)
    if path.is_dir():
        meta_path = path / "config.json"
        if not meta_path.is_file():
            raise PolicyError(f"{path}: not a checkpoint directory (no config.json)")
        try:
            name = json.loads(meta_path.read_text()).get("policy")
        except (OSError, ValueError) as exc:
            raise PolicyError(f"{meta_path}: unreadable ({exc})") from None
        if not isinstance(name, str):
            raise PolicyError(f"{meta_path} names no policy")
        try:
            factory = policy_factory(name)
        except KeyError as exc:
            raise PolicyError(f"{meta_path}: {exc.args[0]}") from None
        return _built(factory, cfg, path, options, spec)
    try:
        factory = policy_factory(str(spec))
    except KeyError as exc:
        raise PolicyError(f"policy '{spec}': neither a checkpoint directory nor {exc.args[0]}") from None
    return _built(factory, cfg, None, options, spec)


def _built(factory: Callable[..., Policy], cfg: CellConfig | None, checkpoint: Path | None, options: dict[str, Any],
           spec: str | Path) -> Policy:
    try:
        return factory(cfg, checkpoint, **options)
    except InputError:
        raise
    except ValueError as exc:  # the loader refused the checkpoint or an option
        raise PolicyError(f"policy {spec}: {exc}") from exc
