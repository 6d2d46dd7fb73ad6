"""The workpiece: which sheet (built-in shape or YAML polygon) with which bonds, and its per-episode draw.

``resolve_workpiece`` turns a shape name or a file into a validated :class:`Workpiece` before any world is
built; ``Workpiece.sample(rng)`` draws one episode's hidden parameters (bond strengths) and pose jitter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from dpaftg_ctrl.config.simulation import (
    BondConfig,
    JitterConfig,
    SheetConfig,
    SimulationConfig,
    WorkpieceFileConfig,
)
from dpaftg_ctrl.drivers.sim.geometry import (
    BUILTIN_SHAPES,
    SheetLayout,
    WorkpieceError,
    builtin_polygon,
    layout_sheet,
    load_workpiece_file,
    validate_polygon,
)

__all__ = ["EpisodeDraw", "Workpiece", "resolve_workpiece"]


@dataclass(frozen=True)
class EpisodeDraw:
    """One episode's randomisation. ``strengths`` are hidden from every policy."""

    scale: float
    offset: tuple[float, float]
    yaw: float
    strengths: np.ndarray

    def hidden(self) -> dict[str, Any]:
        return {"bond_strengths": [round(float(s), 4) for s in self.strengths], "scale": self.scale,
                "offset": list(self.offset), "yaw": self.yaw}


@dataclass(frozen=True)
class Workpiece:
    name: str
    polygon: np.ndarray  # nominal, CCW, sheet frame
    bonds: BondConfig
    sheet: SheetConfig
    jitter: JitterConfig
    source: str = "builtin"
    extra: dict[str, Any] = field(default_factory=dict)

    def layout(self, scale: float = 1.0) -> SheetLayout:
        return layout_sheet(self.polygon * scale, self.bonds.count, self.sheet.flap_width, self.bonds.inset)

    def sample(self, rng: np.random.Generator) -> EpisodeDraw:
        j = self.jitter
        scale = 1.0 + float(rng.uniform(-j.scale, j.scale))
        offset = (float(rng.uniform(-j.xy, j.xy)), float(rng.uniform(-j.xy, j.xy)))
        yaw = float(rng.uniform(-j.yaw, j.yaw))
        b = self.bonds
        s = (np.arange(b.count) + 0.5) / b.count
        phase = rng.uniform(0, 2 * math.pi, size=2)
        weights = rng.dirichlet([1.0, 1.0])
        spatial = weights[0] * np.cos(2 * math.pi * s + phase[0]) + weights[1] * np.cos(4 * math.pi * s + phase[1])
        factor = np.exp(rng.normal(0.0, b.strength_spread, size=b.count) - 0.5 * b.strength_spread ** 2)
        strengths = b.strength_mean * (1.0 + b.spatial_variation * spatial) * factor
        strengths = np.maximum(strengths, b.strength_min)
        return EpisodeDraw(scale=round(scale, 6), offset=(round(offset[0], 6), round(offset[1], 6)),
                           yaw=round(yaw, 6), strengths=strengths)


def _merge(base: Any, override: Any) -> Any:
    return base if override is None else override


def resolve_workpiece(spec: str | Path | None, sim: SimulationConfig) -> Workpiece:
    """A built-in shape name, or a path to a workpiece YAML; the cell's defaults fill what the file omits.

    Raises :class:`WorkpieceError` (a ValueError) with a clear message for an unknown shape, a file that
    cannot be read or validated, or a degenerate polygon.
    """
    spec = sim.workpiece if spec is None else spec
    text = str(spec)
    if text in BUILTIN_SHAPES:
        poly = builtin_polygon(text)
        poly = validate_polygon(poly, bond_count=sim.bonds.count, flap_width=sim.sheet.flap_width, source=text)
        return Workpiece(text, poly, sim.bonds, sim.sheet, sim.jitter)
    path = Path(text)
    if path.suffix not in (".yaml", ".yml") and not path.exists():
        raise WorkpieceError(f"unknown shape '{text}'; built-in shapes: {', '.join(BUILTIN_SHAPES)}, or a "
                             f"workpiece YAML file")
    data = load_workpiece_file(path)
    try:
        cfg = WorkpieceFileConfig.model_validate(data)
    except ValidationError as exc:
        details = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise WorkpieceError(f"{path}: {details}") from None
    bonds = _merge(sim.bonds, cfg.bonds)
    sheet = _merge(sim.sheet, cfg.sheet)
    jitter = _merge(sim.jitter, cfg.jitter)
    if cfg.shape == "polygon":
        if cfg.vertices is None:
            raise WorkpieceError(f"{path}: shape 'polygon' needs 'vertices: [[x, y], ...]'")
        vertices: Any = cfg.vertices
    elif cfg.shape in BUILTIN_SHAPES:
        vertices = builtin_polygon(cfg.shape) if cfg.vertices is None else cfg.vertices
    else:
        raise WorkpieceError(f"{path}: unknown shape '{cfg.shape}'; use 'polygon' with vertices or one of "
                             f"{', '.join(BUILTIN_SHAPES)}")
    poly = validate_polygon(vertices, bond_count=bonds.count, flap_width=sheet.flap_width, source=str(path))
    return Workpiece(cfg.name or path.stem, poly, bonds, sheet, jitter, source=str(path))
