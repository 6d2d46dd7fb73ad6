"""A ``dpaftg planner-node`` child process of a control node (``dpaftg run`` in process mode, ``dpaftg bench
runtime``): waiting for it to come up."""

from __future__ import annotations

import subprocess
import threading
import time

__all__ = ["PlannerNodeError", "wait_for_planner"]


class PlannerNodeError(RuntimeError):
    """The planner node child exited or did not start in time."""


def wait_for_planner(proc: subprocess.Popen, timeout: float) -> None:
    """Block until a planner-node child printed its start line (its session is open), or raise
    PlannerNodeError. Its output goes on to this process's stdout."""
    started = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:  # keep draining: a full pipe would block the child
            if "planner node for cell" in line:
                started.set()
            print(line, end="", flush=True)

    threading.Thread(target=read, name="planner-node-stdout", daemon=True).start()
    deadline = time.monotonic() + timeout
    while not started.wait(0.1):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise PlannerNodeError(f"the planner node did not start (exit code {proc.poll()})")
