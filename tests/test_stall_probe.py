"""The machine-stall probe of bench runtime: it sees a stop of its process, and matches overruns to stalls."""

from __future__ import annotations

import json
import os
import signal
import time

from dpaftg_ctrl.bench.stall_probe import attribute_overruns, start_probe


def test_probe_logs_a_stall_of_its_process(tmp_path) -> None:
    out = tmp_path / "stalls.json"
    proc = start_probe(3.0, out, None)
    try:
        time.sleep(1.5)  # the interpreter is up and probing by now
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(0.08)
        os.kill(proc.pid, signal.SIGCONT)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    result = json.loads(out.read_text())
    assert result["wakes"] > 50
    assert any(length >= 0.05 for _, length in result["stalls"]), result["stalls"]
    assert result["worst_ms"] >= 50


def test_terminated_probe_still_writes_what_it_saw(tmp_path) -> None:
    out = tmp_path / "stalls.json"
    proc = start_probe(60.0, out, None)
    time.sleep(1.5)
    proc.terminate()
    assert proc.wait(30) == 0
    assert json.loads(out.read_text())["wakes"] > 0


def test_overruns_are_matched_to_overlapping_stalls() -> None:
    stalls = [(100.0, 0.030), (200.0, 0.010)]
    overruns = [
        {"at_s": 100.01, "wall_ms": 25.0},  # inside the first stall
        {"at_s": 99.99, "wall_ms": 15.0},  # starts before it, ends inside it
        {"at_s": 150.0, "wall_ms": 40.0},  # no stall near
        {"at_s": 200.012, "wall_ms": 3.0},  # 2 ms after the second stall: within the margin
    ]
    assert attribute_overruns(overruns, stalls) == {"with_machine_stall": 3, "without": 1}
    assert attribute_overruns(overruns, []) == {"with_machine_stall": 0, "without": 4}
