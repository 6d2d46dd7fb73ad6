"""The worked example of docs/safety-testing.md (docs/examples/keepout), made importable for the tests: a
``*.dist-info`` directory declares its entry point, as ``pip install`` of the example package would."""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "keepout"
CELL = EXAMPLE / "cell.yaml"


def register(root: Path, name: str, limits: dict[str, str]) -> Path:
    """Write ``<root>/<name>-0.1.dist-info`` declaring ``limits`` (type -> "module:Class") as dpaftg.limits."""
    info = root / f"{name}-0.1.dist-info"
    info.mkdir(parents=True, exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    lines = ["[dpaftg.limits]", *(f"{k} = {v}" for k, v in limits.items())]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return root


def install(root: Path) -> list[str]:
    """Make the example package and its entry point visible to this process; returns the paths it added (to
    remove afterwards); ``[root, EXAMPLE]`` is what a subprocess needs."""
    register(root, "clamp_keepout", {"keep_out_box": "clamp_keepout.limit:KeepOutBox"})
    added = [p for p in (str(root), str(EXAMPLE)) if p not in sys.path]
    sys.path[:0] = added
    return added


def env(paths: list[str]) -> dict[str, str]:
    """The environment of a subprocess that sees ``paths`` (and one solver thread)."""
    out = dict(os.environ)
    out["PYTHONPATH"] = os.pathsep.join([*paths, out.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out["OMP_NUM_THREADS"] = "1"
    return out
