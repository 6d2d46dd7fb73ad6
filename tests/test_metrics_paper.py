"""The paper's metrics on synthetic episode records."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.metrics import (
    EpisodeRecord,
    abort_cause,
    episode_metrics,
    execution_quality,
    execution_speed,
    outcome,
    peak_force,
    summarize,
)

PHASES = ["approach", "chiseling", "gripper_approach", "chisel_and_peel", "separation"]


def record(peak: float = 20.0, *, peak_phase: int = 1, completed: bool = True, aborted: bool = False,
           events=(), reason: str = "", duration: float = 10.0) -> EpisodeRecord:
    t = np.linspace(0, duration, 101)
    phase = np.repeat(np.arange(5), [20, 20, 20, 20, 21])
    force = np.zeros((101, 3))
    force[:, 2] = 5.0
    i = int(np.flatnonzero(phase == peak_phase)[3])
    force[i] = [peak * 0.6, 0.0, peak * 0.8]  # |F| = peak
    return EpisodeRecord("square", 1, t, force, phase, PHASES, completed, aborted, reason, list(events))


def test_peak_force_counts_only_the_chiseling_phases():
    assert peak_force(record(25.0, peak_phase=1)) == pytest.approx(25.0)
    assert peak_force(record(25.0, peak_phase=3)) == pytest.approx(25.0)
    assert peak_force(record(70.0, peak_phase=4)) == pytest.approx(5.0)  # separation spike not counted


@pytest.mark.parametrize(("peak", "events", "quality"), [
    (20.0, [], 3),
    (29.9, [], 3),
    (30.0, [], 2),
    (20.0, [{"kind": "tool_slip"}], 2),
    (20.0, [{"kind": "tool_slip"}, {"kind": "gripper_slip"}], 1),
    (39.9, [], 2),
    (40.0, [], 1),
    (10.0, [{"kind": "gouge"}], 1),
    (10.0, [{"kind": "bond_release"}] * 16, 3),
])
def test_quality_thresholds(peak, events, quality):
    assert execution_quality(record(peak, events=events)) == quality


def test_abort_is_quality_zero_and_its_cause_is_named():
    rec = record(65.0, aborted=True, completed=False, reason="force_abort: |F| 65.0 N above 60 N")
    m = episode_metrics(rec, reference_time=12.0)
    assert m["quality"] == 0 and not m["success"] and not m["completed"]
    assert m["outcome"] == "abort" and m["abort_reason"] == "excessive_force"
    assert abort_cause("joint_limit: joint 4 at its limit") == "joint_limit"
    assert m["speed"] is None


def test_success_speed_and_unsafe_completion():
    ok = episode_metrics(record(22.0, duration=10.0), reference_time=12.0)
    assert ok["success"] and ok["outcome"] == "success" and ok["speed"] == pytest.approx(1.2)
    unsafe = episode_metrics(record(45.0), reference_time=12.0)
    assert unsafe["completed"] and not unsafe["success"] and unsafe["outcome"] == "unsafe_completion"
    assert outcome(record(10.0, completed=False)) == "incomplete"
    assert execution_speed(0.0, 3.0) is None and execution_speed(4.0, None) is None


def test_summary_aggregates_like_the_paper():
    rows = [episode_metrics(r, 10.0) for r in (record(20.0), record(45.0),
                                               record(70, aborted=True, completed=False, reason="force_abort: x"))]
    s = summarize(rows)
    assert s["trials"] == 3 and s["completion"] == pytest.approx(2 / 3) and s["success"] == pytest.approx(1 / 3)
    assert s["mean_quality"] == pytest.approx((3 + 1 + 0) / 3)
    assert s["mean_peak_force_n"] == pytest.approx(32.5)  # completed trials only
    assert s["outcomes"] == {"success": 1, "unsafe_completion": 1, "abort": 1, "incomplete": 0}
    assert s["abort_causes"] == {"excessive_force": 1}


def test_bad_record_is_refused():
    with pytest.raises(ValueError, match="differ in length"):
        EpisodeRecord("square", 0, np.zeros(3), np.zeros((2, 3)), np.zeros(3), PHASES, True, False)
