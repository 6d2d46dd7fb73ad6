"""Hypothesis strategies over a cell's envelope: the draws of ``sampling.py``, fed by hypothesis so that a failing
example shrinks (toward the simplest floats in each range) and is replayed from hypothesis's database.

    from dpaftg_ctrl.safety.testing.strategies import states, nominals

    @given(state=states(kit), nominal=nominals(kit))
    def test_my_cell(shield, state, nominal): ...

Every strategy takes the ``ShieldKit`` whose envelope it draws from (the plugin's ``shield`` fixture; build it
at module level with ``ShieldKit.from_path`` when a strategy needs it at import time).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.safety.filter import FilterState
from dpaftg_ctrl.safety.testing import sampling
from dpaftg_ctrl.safety.testing.kit import ShieldKit
from dpaftg_ctrl.types import Wrench

__all__ = ["HypothesisSource", "cell_configurations", "joint_positions", "nominals", "states", "wrenches"]


class HypothesisSource:
    """A ``sampling.Source`` that draws every float from hypothesis (shrinkable, bounds included)."""

    def __init__(self, draw: st.DrawFn) -> None:
        self._draw = draw

    def uniform(self, lo: Any, hi: Any) -> np.ndarray:
        lo_b, hi_b = np.broadcast_arrays(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
        out = np.empty(lo_b.shape)
        for i in np.ndindex(lo_b.shape):
            a, b = float(lo_b[i]), float(hi_b[i])
            out[i] = a if a >= b else self._draw(st.floats(a, b, allow_nan=False, allow_infinity=False))
        return out

    def integer(self, n: int) -> int:
        return self._draw(st.integers(0, n - 1))


@st.composite
def joint_positions(draw: st.DrawFn, kit: ShieldKit, robot: str | None = None,
                    mode: str = "mixed") -> dict[str, np.ndarray]:
    """q per arm (or for ``robot`` only), ``mode`` as in ``sampling.draw_joint_positions``."""
    src = HypothesisSource(draw)
    names = [robot] if robot else kit.robot_names
    return {n: sampling.draw_joint_positions(kit, src, n, mode) for n in names}


@st.composite
def states(draw: st.DrawFn, kit: ShieldKit, mode: str = "mixed", consistent: float = 0.75,
           force: float = 45.0) -> FilterState:
    """A FilterState inside (or, per ``mode``, beyond) the cell's envelope; see ``sampling.draw_state``."""
    return sampling.draw_state(kit, HypothesisSource(draw), mode=mode, consistent=consistent, force=force)


@st.composite
def nominals(draw: st.DrawFn, kit: ShieldKit, scale: float = 1.5) -> dict[str, np.ndarray]:
    """A nominal command per arm, up to ``scale`` times the velocity limits."""
    return sampling.draw_nominal(kit, HypothesisSource(draw), scale)


@st.composite
def wrenches(draw: st.DrawFn, kit: ShieldKit, max_force: float = 45.0, stamp: float = 0.0) -> dict[str, Wrench]:
    """A wrench per force sensor of the cell (sensor frame), 0 to ``max_force`` newtons."""
    return sampling.draw_wrenches(kit, HypothesisSource(draw), stamp, max_force)


@st.composite
def cell_configurations(draw: st.DrawFn, base: Mapping[str, Any], rates: tuple[float, ...] = sampling.RATES,
                        workspace: bool = True) -> CellConfig:
    """Accepted cells: ``base`` (a cell file's data) with a drawn control rate and ``safety:`` section
    (``sampling.draw_safety_settings``); drawn sections the loader refuses are rejected (they never run)."""
    src = HypothesisSource(draw)
    boxes = base.get("safety", {}).get("workspace") if workspace else None
    cell = sampling.accepted_cell(base, draw(st.sampled_from(rates)), sampling.draw_safety_settings(src, boxes))
    assume(cell is not None)
    return cell
