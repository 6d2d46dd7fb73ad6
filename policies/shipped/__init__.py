"""Checkpoints that ship with the package: ``dpaftg sim --policy dpaftg`` with no path uses ``dpaftg/`` here.

Each is a checkpoint directory as ``dpaftg train`` writes it (``model.safetensors`` + ``config.json``) plus
``PROVENANCE.json``: the command, the commit and the data that made it, and what it scored. Loading goes
through the same strict checks as any checkpoint (keys, shapes, the cell's robots, sensors and rates), so a
missing or corrupt shipped file is refused with its path before anything moves.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SHIPPED_DIR", "shipped_checkpoint"]

SHIPPED_DIR = Path(__file__).resolve().parent


def shipped_checkpoint(policy: str) -> Path:
    """The shipped checkpoint directory of ``policy``; ``FileNotFoundError`` saying what is missing."""
    path = SHIPPED_DIR / policy
    missing = [name for name in ("config.json", "model.safetensors") if not (path / name).is_file()]
    if missing:
        raise FileNotFoundError(f"no shipped '{policy}' checkpoint: {', '.join(str(path / m) for m in missing)} "
                                "missing (train one with `dpaftg train` and pass its directory)")
    return path
