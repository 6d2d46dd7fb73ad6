"""The codec fuzzers: every target finds nothing in a short run, and the watchdog counts what it must.

The long runs (>= 10,000 cases per target) are the command's job (``dpaftg fuzz all``; figures in
docs/safety.md); here each target runs a few hundred cases through the same supervisor and workers.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.fuzzing import TARGETS, load_target, replay_case, run_fuzz, run_target
from dpaftg_ctrl.fuzzing.mutate import Mutator

HERE = Path(__file__).resolve().parent
PLANTED = "fuzz_planted:PlantedTarget"


def test_every_codec_fuzzer_runs_its_cases_with_no_defect_and_no_hang() -> None:
    report = run_fuzz(list(TARGETS), cases=200, seed=11)
    for rep in report.targets:
        assert rep.ok, (rep.line(), rep.defects)
        assert rep.run == 200 and rep.hangs == 0 and rep.exceptions == 0 and rep.check_failures == 0
        assert rep.accepted > 0 and rep.refused > 0, rep.line()  # both sides of every codec were reached
        for kind in ("random", "truncated", "bit_flip", "extreme_number"):
            assert rep.by_kind.get(kind, 0) > 0, (rep.target, rep.by_kind)
    assert report.ok and set(report.to_dict()["targets"]) == {"bus", "fri", "rdt", "can"}


def test_the_watchdog_counts_hangs_stray_exceptions_failed_checks_and_crashes_and_goes_on() -> None:
    rep = run_target(PLANTED, 12, seed=0, timeout_s=1.0, pythonpath=[str(HERE)])
    assert rep.run == 12  # every case ran or was counted, past both hangs and the crash
    assert rep.hangs == 2 and rep.hang_cases == [3, 4]  # blocked in C (sleep) and a Python loop
    assert rep.exceptions == 2 and rep.exception_types == {"KeyError": 1, "worker died": 1}
    assert rep.check_failures == 1
    assert rep.worker_restarts == 3  # a fresh worker after each hang and after the crash
    # the other cases: 0 1 2 6 9 10 11 -> even ones accepted, odd ones refused with the documented type
    assert rep.accepted == 4 and rep.refused == 3
    assert not rep.ok
    outcomes = {d["index"]: d["outcome"] for d in rep.defects}
    assert outcomes == {3: "hang", 4: "hang", 5: "exception", 7: "check_failure", 8: "exception"}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_a_case_replays_alone_to_the_same_bytes_and_outcome(name: str) -> None:
    target = load_target(name)
    target.setup()
    for index in range(123, 143):
        a = target.describe(target.generate(Mutator.for_case(4, index)))
        assert a == target.describe(target.generate(Mutator.for_case(4, index)))
    assert a != target.describe(target.generate(Mutator.for_case(5, index)))
    out = replay_case(name, 4, index)
    assert out["case"] == a and out["outcome"] in ("accepted", "refused")


def test_unknown_targets_are_refused_with_the_known_names() -> None:
    with pytest.raises(ValueError, match="known"):
        load_target("zigbee")


def test_the_command_prints_counts_and_writes_json(tmp_path, capsys) -> None:
    path = tmp_path / "fuzz.json"
    assert main(["fuzz", "bus", "--cases", "60", "--seed", "2", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "bus: 60 cases" in out and "0 other exceptions" in out and "0 hangs" in out
    report = json.loads(path.read_text())
    assert report["ok"] and report["targets"]["bus"]["run"] == 60 and report["targets"]["bus"]["documented"] == \
        "DecodeError"
    assert main(["fuzz", "bus", "--replay", "5", "--seed", "2"]) == 0
    assert json.loads(capsys.readouterr().out)["index"] == 5


def test_the_command_exits_1_on_a_defect(monkeypatch, capsys) -> None:
    monkeypatch.setitem(TARGETS, "bus", PLANTED)
    monkeypatch.setenv("PYTHONPATH", str(HERE))
    assert main(["fuzz", "bus", "--cases", "3", "--timeout", "1"]) == 0  # cases 0-2 are fine
    assert main(["fuzz", "bus", "--cases", "6", "--timeout", "1"]) == 1
    assert "DEFECTS FOUND" in capsys.readouterr().out
