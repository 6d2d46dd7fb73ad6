"""The clamp's keep-out box, tested as the shield's own limits are (the dpaftg_shield plugin's fixtures)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpaftg_ctrl.safety.filter import FilterState
from dpaftg_ctrl.safety.testing import ShieldKit, assert_holds, assert_result_safe
from dpaftg_ctrl.safety.testing.strategies import nominals, states


@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_every_result_keeps_the_shields_promises(shield: ShieldKit, data: st.DataObject) -> None:
    """With the keep-out row stacked in: every hard row holds, or the result brakes as the fallback promises."""
    state, nominal = data.draw(states(shield)), data.draw(nominals(shield))
    shield.reset()
    assert_result_safe(shield, state, shield.filter.filter(state, nominal))


def test_the_row_measures_the_approach_to_the_clamp(shield: ShieldKit) -> None:
    """First order: the row's A qd is the rate at which the separation from the box changes."""
    box = next(lim for lim in shield.user_limits if lim.name == "keep_out[chisel_arm]")
    q = shield.home["chisel_arm"]
    state = FilterState(0.0, {"chisel_arm": q}, {"chisel_arm": np.zeros(7)})
    rows = next(r for lim, r in shield.general_rows(state) if lim.name == box.name)
    toward = shield.tool_velocity_command("chisel_arm", q, [0.1, 0.1, 0.0])
    h0, _ = box.separation(shield.tool_position("chisel_arm", q))
    h1, _ = box.separation(shield.tool_position("chisel_arm", q + 1e-6 * toward))
    assert (h1 - h0) / 1e-6 == pytest.approx(rows.A[0] @ toward, rel=1e-3)
    assert rows.A[0] @ toward < 0.0 < rows.hi[0]  # approaching shrinks it; moving away is never limited


def test_driving_the_chisel_at_the_clamp_never_reaches_it(shield: ShieldKit) -> None:
    assert_holds(shield, "keep_out[chisel_arm]:approach", cases=50)
