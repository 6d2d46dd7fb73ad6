"""Checkpoints: a directory with ``model.safetensors`` (prefixed keys: vqvae., planner., motion.) and
``config.json`` = {"policy", "format_version", "config", "normalizers", "dataset", ...}. No pickle anywhere.

Loading rebuilds the networks from the stored config and dataset spec and refuses any missing, unexpected or
mis-shaped tensor, so a checkpoint whose config does not match its weights fails with the offending keys.
Before that, the files themselves are checked: ``config.json`` must be a JSON object in UTF-8; the weights
file must parse as safetensors (an empty, truncated or garbled one does not), hash to the ``weights_sha256``
that ``config.json`` records (written since that key exists: a flipped bit in the tensor data is caught
too), and hold finite numbers only. Every refusal is a :class:`CheckpointError` naming the file.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import ValidationError
from torch import nn

__all__ = ["FORMAT_VERSION", "CheckpointError", "check_state", "read_checkpoint", "stored_config", "write_checkpoint"]

FORMAT_VERSION = 1
WEIGHTS = "model.safetensors"
META = "config.json"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing or corrupt files, non-finite weights, wrong policy or version,
    config/weights mismatch."""


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_checkpoint(path: str | Path, tensors: Mapping[str, torch.Tensor], meta: Mapping[str, Any]) -> Path:
    """Write weights then metadata (each atomically); ``meta`` must hold policy, config, normalizers, dataset."""
    from safetensors.torch import save

    for key in ("policy", "config", "normalizers", "dataset"):
        if key not in meta:
            raise ValueError(f"checkpoint metadata lacks '{key}'")
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    flat = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    weights = save(flat)
    _atomic_write(path / WEIGHTS, weights)
    body = {"format_version": FORMAT_VERSION, **meta, "weights_sha256": hashlib.sha256(weights).hexdigest()}
    _atomic_write(path / META, json.dumps(body, indent=1, allow_nan=False).encode())
    return path


def read_checkpoint(path: str | Path, policy: str | None = None, device: str | torch.device = "cpu"
                    ) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    from safetensors.torch import load

    path = Path(path)
    if not (path / META).is_file() or not (path / WEIGHTS).is_file():
        raise CheckpointError(f"{path} is not a checkpoint directory (needs {META} and {WEIGHTS})")
    try:
        meta = json.loads((path / META).read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path / META}: not valid JSON ({exc})") from None
    except OSError as exc:
        raise CheckpointError(f"{path / META}: cannot be read ({exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path / META}: a JSON {type(meta).__name__}, not an object")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format {meta.get('format_version')} is not {FORMAT_VERSION}")
    if policy is not None and meta.get("policy") != policy:
        raise CheckpointError(f"{path}: a checkpoint of policy '{meta.get('policy')}', not '{policy}'")
    try:
        raw = (path / WEIGHTS).read_bytes()
    except OSError as exc:
        raise CheckpointError(f"{path / WEIGHTS}: cannot be read ({exc})") from None
    try:
        tensors = load(raw)
    except Exception as exc:  # safetensors raises its own error type for an empty, truncated or garbled file
        raise CheckpointError(f"{path / WEIGHTS}: not a readable safetensors file ({exc})") from None
    recorded = meta.get("weights_sha256")
    if recorded is not None and hashlib.sha256(raw).hexdigest() != recorded:
        raise CheckpointError(f"{path / WEIGHTS}: its SHA-256 differs from the one {META} records (the file was "
                              f"corrupted or replaced after it was written)")
    bad = [name for name, t in tensors.items() if t.is_floating_point() and not _finite(t)]
    if bad:
        raise CheckpointError(f"{path / WEIGHTS}: {len(bad)} tensor(s) hold NaN or inf: {', '.join(sorted(bad)[:6])}")
    if str(device) != "cpu":
        tensors = {name: t.to(device) for name, t in tensors.items()}
    return meta, tensors


def _finite(t: torch.Tensor) -> bool:
    """No NaN or inf in a CPU tensor (numpy for the dtypes it knows: torch's elementwise ops on a busy machine
    cost ~3 ms each in thread hand-offs, a second for a checkpoint's 160 tensors)."""
    if t.dtype in (torch.float16, torch.float32, torch.float64):
        return bool(np.isfinite(t.numpy()).all())
    return bool(torch.isfinite(t).all())


def check_state(module: nn.Module, tensors: Mapping[str, torch.Tensor], source: str) -> None:
    """Load ``tensors`` into ``module`` after a strict key and shape check with a readable refusal."""
    own = module.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    shapes = [f"{k}: weights {tuple(tensors[k].shape)} vs config {tuple(own[k].shape)}"
              for k in sorted(set(own) & set(tensors)) if tuple(tensors[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        lines = []
        if shapes:
            lines.append(f"{len(shapes)} tensor(s) of another shape: " + "; ".join(shapes[:6]))
        if missing:
            lines.append(f"{len(missing)} tensor(s) missing: " + ", ".join(missing[:6]))
        if unexpected:
            lines.append(f"{len(unexpected)} unexpected tensor(s): " + ", ".join(unexpected[:6]))
        raise CheckpointError(f"{source}: the weights do not match the model its config describes -- "
                              + " | ".join(lines))
    module.load_state_dict(dict(tensors), strict=True)


def stored_config(model: type[Any], stored: Mapping[str, Any]) -> dict[str, Any]:
    """A checkpoint's stored config as the pydantic ``model`` dumps it today, with the defaults of keys added
    since it was written filled in (such a key at its default is no difference from a new config); as stored
    when it no longer validates (every changed key then differs)."""
    try:
        return model.model_validate(stored).model_dump(mode="json")
    except ValidationError:
        return dict(stored)


def validation_message(exc: ValidationError) -> str:
    return "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors())
