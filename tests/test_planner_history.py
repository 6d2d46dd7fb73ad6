"""The planner's strided history: training rows (``history_rows``) are the rows the runtime hands the planner
(``SensorHistory.window``), padding at the episode start included."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.policies.data.windows import history_rows
from dpaftg_ctrl.runtime.history import SensorHistory


@pytest.mark.parametrize(("steps", "stride"), [(12, 1), (24, 10), (5, 3), (1, 7)])
def test_training_history_rows_are_the_runtime_window(steps: int, stride: int) -> None:
    hist = SensorHistory({"arm": 1}, [], [], capacity=steps * stride + 1)
    for i in range(60):
        hist.append(float(i), {"arm": np.array([float(i)])}, {}, {})
        _, q, _, _ = hist.window(steps, stride)
        np.testing.assert_array_equal(q["arm"][:, 0], history_rows(i, steps, stride).astype(float))
