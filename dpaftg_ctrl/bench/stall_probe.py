"""A machine-stall probe for ``dpaftg bench runtime``: is an overrun the loop's fault or the machine's?

A separate process at a SCHED_FIFO priority above the control loop's (where permitted) sleeps in short
steps and logs every wake-up that came late by more than ``threshold``. Nothing of ours can delay it (it
outranks the loop and needs almost no CPU), so a late wake-up means the kernel or, on a virtual machine,
the host held the whole guest. An overrun that overlaps such a stall is the machine's; one that does not
is the loop's own (like cyclictest, in the same run as the loop).

    python -m dpaftg_ctrl.bench.stall_probe --duration 60 --out stalls.json [--priority 50]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["attribute_overruns", "probe", "start_probe"]

STEP_S = 0.002  # sleep per step: ~1 % of a core in wake-ups
THRESHOLD_S = 0.003  # a wake-up later than this is a stall
MARGIN_S = 0.005  # an overrun within this of a stall coincides with it


def probe(duration: float, step: float = STEP_S, threshold: float = THRESHOLD_S,
          priority: int | None = None) -> dict[str, Any]:
    """Sleep ``step`` at a time for ``duration`` s; every wake-up later than ``threshold`` is a stall
    ``(start, length)`` on the monotonic clock (the one ``time.perf_counter`` reads)."""
    fifo = False
    if priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = True
        except (OSError, AttributeError):
            pass
    stop = False

    def _stop(*_: Any) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    stalls: list[tuple[float, float]] = []
    worst = 0.0
    wakes = 0
    clock = time.perf_counter
    end = clock() + duration
    while not stop and clock() < end:
        due = clock() + step
        time.sleep(step)
        late = clock() - due
        wakes += 1
        worst = max(worst, late)
        if late > threshold:
            stalls.append((due, late))
    return {"wakes": wakes, "stalls": stalls, "worst_ms": worst * 1e3, "fifo": fifo, "priority": priority,
            "threshold_ms": threshold * 1e3}


def start_probe(duration: float, out: Path, priority: int | None) -> Any:
    """The probe as a child process writing ``out`` when it ends (or is terminated)."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "dpaftg_ctrl.bench.stall_probe", "--duration", str(duration), "--out", str(out)]
    if priority is not None:
        cmd += ["--priority", str(priority)]
    return subprocess.Popen(cmd)


def attribute_overruns(overruns: Sequence[dict[str, Any]], stalls: Sequence[Sequence[float]],
                       margin: float = MARGIN_S) -> dict[str, int]:
    """How many logged overruns (``at_s``, ``wall_ms``) overlap a stall the probe saw, within ``margin``."""
    machine = 0
    for o in overruns:
        t0 = float(o["at_s"]) - margin
        t1 = float(o["at_s"]) + float(o["wall_ms"]) * 1e-3 + margin
        if any(start < t1 and start + length > t0 for start, length in stalls):
            machine += 1
    return {"with_machine_stall": machine, "without": len(overruns) - machine}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--priority", type=int, default=None, help="SCHED_FIFO priority (above the control loop's)")
    p.add_argument("--threshold-ms", type=float, default=THRESHOLD_S * 1e3)
    args = p.parse_args(argv)
    result = probe(args.duration, threshold=args.threshold_ms * 1e-3, priority=args.priority)
    args.out.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
