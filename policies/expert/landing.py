"""Where the expert's approach lands: how far outside its first edge, along the heading (``Strategy.landing``).

"edge" lands ``standoff`` outside the drawn edge, so the landing follows the sheet's draw. "nominal" lands
``standoff`` outside where that edge lies under the sheet's undrawn pose (the substrate's centre, no offset,
yaw or scale), so the landing is one pose whatever the draw and the entry is as long as the draw makes it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dpaftg_ctrl.policies.expert.strategy import Strategy

__all__ = ["MAX_STANDOFF", "MIN_STANDOFF", "entry_standoff"]

MIN_STANDOFF, MAX_STANDOFF = 0.004, 0.05  # m outside the first edge a "nominal" landing may be


def entry_standoff(strategy: Strategy, ctx: dict[str, Any], flap: dict[str, Any],
                   substrate_xy: tuple[float, float] | np.ndarray | None) -> float:
    """The landing's distance outside ``flap``'s edge along its heading (m), from the task context ``ctx``."""
    if strategy.landing == "edge":
        return strategy.standoff
    if substrate_xy is None:
        raise ValueError("landing 'nominal' needs the substrate's centre (the cell's simulation section)")
    c, s = math.cos(ctx["yaw"]), math.sin(ctx["yaw"])
    undraw = np.array([[c, s], [-s, c]])  # rot_z(-yaw)
    edge, heading = np.array(flap["edge_point"]), -np.array(flap["normal"])
    nominal = np.asarray(substrate_xy, dtype=np.float64) + undraw @ (edge - np.array(ctx["center"])) / ctx["scale"]
    landing = nominal - (undraw @ heading) * strategy.standoff
    # an edge drawn nearer than the landing: land just outside it instead of on the sheet
    return float(np.clip(np.dot(edge - landing, heading), MIN_STANDOFF, MAX_STANDOFF))
