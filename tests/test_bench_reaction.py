"""``dpaftg bench reaction``: the wrench tap at the sensor reading, the transient finders and the reaction
measure on synthetic traces, and the benchmark end to end on short episodes with the scripted expert (a
step injected during chiseling) and the shipped DPA-FTG checkpoint (a step at a fixed time: it does not yet
reach the sheet)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dpaftg_ctrl.bench.transient import (
    Trace,
    WrenchTap,
    find_releases,
    find_triggers,
    fixed_triggers,
    overshoot,
    reaction_ticks,
    run_trace,
)
from dpaftg_ctrl.cli import main
from dpaftg_ctrl.types import Wrench


class _Sensor:  # test double: a sensor that returns a fixed reading
    name = "ft"

    def __init__(self):
        self.reading = Wrench(1.0, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3])

    def read(self):
        return self.reading


def test_the_tap_passes_readings_through_until_armed():
    inner = _Sensor()
    tap = WrenchTap(inner)
    assert tap.read() is inner.reading and tap.name == "ft"
    tap.offset = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    w = tap.read()
    assert w.stamp == 1.0 and list(w.force) == [1.0, 2.0, 13.0] and list(w.torque) == [0.1, 0.2, 0.3]
    tap.offset, tap.hold = None, np.arange(6.0)
    assert list(tap.read().as_vector()) == list(np.arange(6.0)) and tap.read().stamp == 1.0


def _trace(force, contact, releases=(), dt=0.1):
    tr = Trace(dt=dt)
    for k, (f, c) in enumerate(zip(force, contact, strict=True)):
        tr.t.append(k * dt)
        tr.force.append(f)
        tr.contact.append(c)
        tr.command.append(np.zeros(2))
        tr.measured.append(np.zeros(6))
    tr.releases = list(releases)
    return tr


def test_triggers_wait_for_chiseling_and_land_on_a_pressing_tick():
    force = [0, 0, 5, 1, 5, 1, 5, 0, 5, 0, 5, 5, 5, 5]
    contact = [False] * 14  # the wedge may touch the substrate only: pressing counts by force
    # first press at tick 2; settle 0.3 s = 3 ticks -> tick 6 is the first pressing tick after -> inject from
    # tick 7; spacing 0.4 s = 4 ticks -> the next pressing tick k with k + 1 >= 11 is 10 -> inject from 11
    assert find_triggers(_trace(force, contact), contact_n=3.0, settle_s=0.3, spacing_s=0.4, count=3) == [7, 11]
    assert find_triggers(_trace([0] * 5, [False] * 5), contact_n=3.0, settle_s=0.0, spacing_s=0.1, count=1) == []


def test_fixed_triggers_walk_through_the_phases_of_a_slower_loop():
    # 3 seeds x 2 injections, 36-tick spacing: unstaggered every one lands at phase 0 of RDP's 3-tick decoder
    flat = [k for i in range(3) for k in fixed_triggers(360, spacing=36, count=2, stagger=0, index=i)]
    assert {k % 3 for k in flat} == {0}
    walked = [k for i in range(3) for k in fixed_triggers(360, spacing=36, count=2, stagger=1, index=i)]
    assert walked == [360, 397, 361, 398, 362, 399]
    assert sorted(k % 3 for k in walked) == [0, 0, 1, 1, 2, 2]  # every phase, equally often


def test_releases_are_grouped_into_bursts():
    tr = _trace([0.0] * 20, [False] * 20, releases=[0.51, 0.52, 0.55, 1.2, 1.21])
    assert find_releases(tr, count=5) == [6, 12]  # first tick at or after each burst's first release
    assert find_releases(tr, count=1) == [6]


def test_reaction_is_the_first_tick_differing_by_more_than_the_threshold():
    ref = np.zeros((10, 3))
    run = ref.copy()
    run[5, 1] = 0.005  # below a 0.01 threshold
    run[7, 2] = -0.02
    assert reaction_ticks(ref, run, 4, threshold=0.01, window=5) == (3, True)
    assert reaction_ticks(ref, run, 4, threshold=0.01, window=2) == (None, True)  # not within the window
    early = run.copy()
    early[1, 0] = 1e-6  # the runs differ before the transient: not a valid pair
    assert reaction_ticks(ref, early, 4, threshold=0.01, window=5)[1] is False
    assert overshoot([1.0, 2.0, 8.0, 3.0, 9.0], 2, 1) == pytest.approx(6.0)
    assert overshoot([1.0, 2.0], 0, 1) is None


def test_run_trace_restores_the_sensor_and_changes_nothing_unarmed():
    """Two fresh sessions of a seed, one tapped but never armed: the same commands and readings tick for tick
    (the reaction measure rests on this determinism)."""
    from dpaftg_ctrl.runtime.session import SimSession

    traces = []
    for arm in (None, lambda k, tap, tr: None):
        session = SimSession("configs/cells/sim_pair.yaml", "expert", "square")
        try:
            original = session.cell.force_sensors["chisel_ft"]
            traces.append(run_trace(session, 3, max_duration=0.4, planner_latency=0.1, sensor="chisel_ft",
                                    arm=arm))
            assert session.cell.force_sensors["chisel_ft"] is original
            if arm is None:
                with pytest.raises(ValueError, match="no force sensor 'nope'"):
                    run_trace(session, 3, max_duration=0.1, planner_latency=0.1, sensor="nope")
        finally:
            session.close()
    a, b = traces
    assert a.ticks == b.ticks == 24
    assert np.array_equal(a.commands(), b.commands()) and np.array_equal(a.measured, b.measured)


def test_bench_reaction_measures_the_expert_and_skips_a_missing_baseline(tmp_path, capsys):
    out = tmp_path / "reaction.json"
    assert main(["bench", "reaction", "--policy", "Expert=expert", "--policy", "RDP=runs/no_such_rdp",
                 "--seeds", "1", "--injections", "1", "--releases", "0", "--window", "0.2", "--max-duration",
                 "4.0", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "RDP: no checkpoint at runs/no_such_rdp (skipped" in text and "| Expert |" in text
    assert "0.01 rad/s" in text
    report = json.loads(out.read_text())
    assert [m["name"] for m in report["methods"]] == ["Expert"]
    (inj,) = report["methods"][0]["injections"]
    assert inj["deterministic"] is True  # the injection run matched the reference tick for tick before it
    assert inj["t"] < 4.0 and inj["force_before_n"] >= 3.0  # during chiseling: pressing on the sheet
    assert np.linalg.norm(inj["step_n"]) == pytest.approx(10.0, abs=1e-2)
    assert inj["reaction_ticks"] is not None and inj["reaction_ticks"] <= 12  # the expert reacts to force
    summary = report["methods"][0]["injected"]
    assert summary["valid"] == summary["reacted"] == 1 and summary["reaction_ticks"]["median"] == \
        inj["reaction_ticks"]
    assert report["settings"]["threshold_rad_s"] == 0.01 and report["settings"]["window_ticks"] == 12


def test_bench_reaction_runs_the_shipped_checkpoint(tmp_path):
    out = tmp_path / "reaction.json"
    assert main(["bench", "reaction", "--policy", "DPA-FTG=dpaftg", "--seeds", "1", "--injections", "1",
                 "--releases", "0", "--trigger-time", "0.5", "--window", "0.2", "--max-duration", "0.8",
                 "--json", str(out)]) == 0
    m = json.loads(out.read_text())["methods"][0]
    (inj,) = m["injections"]
    assert m["policy"] == "dpaftg" and inj["tick"] == 30 and inj["deterministic"] is True
    assert inj["reaction_ticks"] is None or 0 <= inj["reaction_ticks"] <= 12


def test_bench_reaction_refuses_an_unknown_policy_before_anything_runs(capsys):
    assert main(["bench", "reaction", "--policy", "Ghost=no_such_policy", "--seeds", "1"]) == 2
    assert "Ghost (no_such_policy)" in capsys.readouterr().err


def test_the_acceptance_line_compares_the_full_method_with_its_open_loop_rivals():
    from dpaftg_ctrl.bench.reaction import acceptance

    def method(name, median):
        return {"name": name, "injected": {"reaction_ticks": {"median": median}}}

    report = {"methods": [method("DPA-FTG", 1.0), method("RDP", 3.0), method("DP-Vanilla", float("inf"))]}
    acc = acceptance(report)
    assert acc["at_most_two_ticks"] is True
    assert acc["below"] == {"RDP": True, "DP w/ Force": None, "DP-Vanilla": True}
    assert acceptance({"methods": [method("DPA-FTG", 3.0), method("RDP", 2.0)]})["below"]["RDP"] is False
    assert acceptance({"methods": []})["at_most_two_ticks"] is None
