"""The expert's strategies: the distinct valid ways a demonstrator separates the sheet, drawn per episode.

Attack angle, the chiseling primitive (oscillate-forward vs lever-pry), the direction around the perimeter,
and the corner handling (retract-and-pivot vs a gradual sweep) -- the multimodality DPA-FTG's codebook must
capture. A segment may switch primitive (``switch_prob``), as a human changes technique along an edge.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["PRIMITIVES", "Strategy", "drawn", "sample_strategy"]

PRIMITIVES = ("oscillate_forward", "lever_pry")
APPROACHES = ("pull", "glide")
LANDINGS = ("edge", "nominal")


@dataclass(frozen=True)
class Strategy:
    attack_deg: float = 14.0  # shaft pitch below horizontal
    primitive: str = "oscillate_forward"
    direction: int = 1  # +1: counter-clockwise along the perimeter, -1: clockwise
    corner: str = "pivot"  # "pivot": retract, turn at the corner, re-insert; "sweep": turn while sliding
    osc_hz: float = 12.0
    osc_amp: float = 0.0008  # m along the heading (12 Hz at 1 mm is ~6 m/s^2: within the shield's limits)
    insert_speed: float = 0.008  # m/s
    # m/s of the advance from outside the edge into the stroke band (depth < 0.6 insert_depth); None: insert_speed.
    # At 8 mm/s the entry is 1.6 mm per 0.2 s skill window under a 12 Hz stroke of 60 mm/s peak: a codebook
    # of 16 learned no code for it (docs/learning.md, sixth round)
    entry_speed: float | None = None
    insert_depth: float = 0.012  # m under the edge
    # m outside the first edge where the approach lands, before the entry. A learned approach lands at one pose
    # whatever the sheet's draw (+-10 mm, +-0.08 rad): 8 mm puts it over the sheet on about half of the episodes
    # (docs/learning.md, sixth round); a wider standoff leaves the edge to be met by the entry, in contact
    standoff: float = 0.008
    # what the standoff is measured from. "edge": the drawn first edge, so the landing follows the sheet's draw
    # and every entry is ``standoff`` long. "nominal": where that edge lies under the sheet's undrawn pose, so the
    # landing is one pose whatever the draw (as a learned approach lands) and the entry is as long as the draw
    # makes it; a learned planner must then see, not count, when the blade is under (docs/learning.md, item 50)
    landing: str = "edge"
    entry_pause: float = 0.0  # s held still at the landing before the entry advances (the first edge only)
    pry_deg: float = 8.0
    switch_prob: float = 0.25
    force_reaction: bool = True
    back_off_force: float = 16.0  # N: stop advancing and back off above this
    retreat_force: float = 24.0  # N: retreat fast above this
    contact_force: float = 3.0  # N pressed on the substrate while sliding under the edge
    flaps_to_chisel: int = 4
    # "pull": the pose gains pull the tool from home to the first edge (fast: 87 deg in 0.7 s); "glide": one
    # smoothstep in position and orientation (docs/learning.md, fifth round)
    approach: str = "pull"

    def __post_init__(self) -> None:
        if self.approach not in APPROACHES:
            raise ValueError(f"approach: {self.approach!r} is not one of {list(APPROACHES)}")
        if self.entry_speed is not None and not 0.0 < self.entry_speed <= 0.1:
            raise ValueError(f"entry_speed: {self.entry_speed!r} m/s is not in (0, 0.1]")
        if not 0.004 <= self.standoff <= 0.04:
            raise ValueError(f"standoff: {self.standoff!r} m is not in [0.004, 0.04]")
        if self.landing not in LANDINGS:
            raise ValueError(f"landing: {self.landing!r} is not one of {list(LANDINGS)}")
        if not 0.0 <= self.entry_pause <= 2.0:
            raise ValueError(f"entry_pause: {self.entry_pause!r} s is not in [0, 2]")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def drawn(overrides: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
    """The overrides with each ``[lo, hi]`` pair replaced by a uniform draw from it (in key order), so that an
    option such as ``standoff=[0.012, 0.03]`` varies per episode."""
    out = dict(overrides)
    for key, value in overrides.items():
        if isinstance(value, list | tuple):
            if len(value) != 2 or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value) \
                    or value[1] < value[0]:
                raise ValueError(f"{key}: a range is [lo, hi] with lo <= hi, got {value!r}")
            out[key] = float(rng.uniform(value[0], value[1]))
    return out


def sample_strategy(rng: np.random.Generator, **overrides: Any) -> Strategy:
    """One episode's strategy; ``overrides`` fix fields, or (``[lo, hi]``) draw them after the others, so that
    the rest of the draw is the same with or without them."""
    s = Strategy(
        attack_deg=float(rng.uniform(10.0, 20.0)),
        primitive=str(rng.choice(PRIMITIVES)),
        direction=int(rng.choice([-1, 1])),
        corner=str(rng.choice(["pivot", "sweep"])),
        osc_hz=float(rng.uniform(10.5, 14.0)),
        osc_amp=float(rng.uniform(0.0006, 0.001)),
        insert_speed=float(rng.uniform(0.006, 0.010)),
        pry_deg=float(rng.uniform(6.0, 10.0)),
    )
    return Strategy(**{**s.to_dict(), **drawn(overrides, rng)}) if overrides else s
