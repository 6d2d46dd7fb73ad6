"""Run a fuzz target over N cases under a watchdog, and count what happened.

The cases run in a worker process (``python -m dpaftg_ctrl.fuzzing.worker``; its own interpreter, an address
space limit, one BLAS thread). Before each case the worker tells the supervising process the case's index
over a pipe, and after it the outcome. The supervisor is the watchdog: when a case has run for longer than
``timeout_s`` it kills the worker, counts a hang at that case and starts a fresh worker at the next one, so a
decode that never returns (in Python or in C) is found and named instead of stalling the run. A worker that
dies (a crash in C, memory exhausted) is counted as a defect at the case it was running.

Case ``i`` of seed ``s`` is drawn from its own generator (``Mutator.for_case(s, i)``): it replays
alone (:func:`replay_case`), and the counts of a run do not depend on where a worker was restarted.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import struct
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from dpaftg_ctrl.fuzzing.mutate import KINDS, Mutator
from dpaftg_ctrl.fuzzing.target import TARGETS, Case, FuzzCheckError, FuzzTarget, load_target

__all__ = ["FuzzReport", "TargetReport", "replay_case", "run_fuzz", "run_target"]

DEFAULT_TIMEOUT_S = 5.0  # per case; a decode takes microseconds, this only has to outlast a loaded machine
STARTUP_TIMEOUT_S = 60.0
MEMORY_LIMIT_BYTES = 4 << 30  # address space of a worker: a decode that allocates without bound fails there
KEEP_DEFECTS = 20  # defects described in a report (all are counted)
_REC = struct.Struct("<cIBd")  # code, case index, mutation kind, seconds the case took (0 at its start)
_LEN = struct.Struct("<I")
_START, _ACCEPTED, _REFUSED, _CHECK, _EXCEPTION, _GENERATOR, _SETUP, _DONE = (
    b"S", b"A", b"R", b"C", b"E", b"G", b"X", b"Z")
_DETAILED = (_CHECK, _EXCEPTION, _GENERATOR, _SETUP)


@dataclass
class TargetReport:
    """The counts of one target's run. ``ok``: no defect, no hang, every case run."""

    target: str
    description: str
    documented: str  # the codec's documented refusal type(s)
    seed: int
    cases: int
    timeout_s: float
    run: int = 0  # cases that finished (accepted, refused or a defect), plus hangs
    accepted: int = 0
    refused: int = 0  # with the documented error type
    exceptions: int = 0  # escaped with another type (or killed the worker)
    check_failures: int = 0  # accepted, but what was decoded broke a check
    hangs: int = 0  # ran past the watchdog
    generator_errors: int = 0  # the fuzzer's own fault
    worker_restarts: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)
    exception_types: dict[str, int] = field(default_factory=dict)
    defects: list[dict[str, Any]] = field(default_factory=list)  # the first KEEP_DEFECTS
    hang_cases: list[int] = field(default_factory=list)
    slowest_case_s: float = 0.0
    wall_s: float = 0.0

    @property
    def defect_count(self) -> int:
        return self.exceptions + self.check_failures

    @property
    def ok(self) -> bool:
        return (self.defect_count == 0 and self.hangs == 0 and self.generator_errors == 0
                and self.run == self.cases)

    def line(self) -> str:
        return (f"{self.target}: {self.run} cases, {self.accepted} accepted, {self.refused} refused with "
                f"{self.documented}, {self.exceptions} other exceptions, {self.check_failures} check failures, "
                f"{self.hangs} hangs (watchdog {self.timeout_s:g} s); slowest case {self.slowest_case_s * 1e3:.2f} "
                f"ms, {self.wall_s:.1f} s")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ok"] = self.ok
        d["defect_count"] = self.defect_count
        return d


@dataclass
class FuzzReport:
    seed: int
    cases: int
    targets: list[TargetReport]

    @property
    def ok(self) -> bool:
        return all(t.ok for t in self.targets)

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "cases": self.cases, "ok": self.ok,
                "targets": {t.target: t.to_dict() for t in self.targets}}


# -- one case ---------------------------------------------------------------------------------------------

def _generate(target: FuzzTarget, seed: int, index: int) -> Case:
    return target.generate(Mutator.for_case(seed, index))


def _classify(target: FuzzTarget, case: Case) -> tuple[bytes, BaseException | None]:
    try:
        target.run(case)
    except target.documented:
        return _REFUSED, None
    except FuzzCheckError as exc:
        return _CHECK, exc
    except Exception as exc:
        return _EXCEPTION, exc
    return _ACCEPTED, None


def _detail(exc: BaseException, index: int, case: Case | None, target: FuzzTarget) -> dict[str, Any]:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f"{tb[-1].filename}:{tb[-1].lineno} in {tb[-1].name}" if tb else ""
    return {"index": index, "kind": None if case is None else case.kind, "type": type(exc).__name__,
            "message": str(exc)[:400], "where": where,
            "case": None if case is None else target.describe(case)}


def replay_case(spec: str, seed: int, index: int) -> dict[str, Any]:
    """Run case ``index`` of ``seed`` in this process (no watchdog): its outcome, and the traceback if any."""
    target = load_target(spec)
    target.setup()
    case = _generate(target, seed, index)
    code, exc = _classify(target, case)
    names = {_ACCEPTED: "accepted", _REFUSED: "refused", _CHECK: "check_failure", _EXCEPTION: "exception"}
    out: dict[str, Any] = {"target": spec, "seed": seed, "index": index, "kind": case.kind,
                           "case": target.describe(case), "outcome": names[code]}
    if exc is not None:
        out["error"] = f"{type(exc).__name__}: {exc}"
        out["traceback"] = "".join(traceback.format_exception(exc))
    return out


# -- the worker -------------------------------------------------------------------------------------------

def _limit_memory(limit: int) -> None:
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        if soft == resource.RLIM_INFINITY or soft > limit:
            resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    except (ImportError, ValueError, OSError):
        pass


def _worker(spec: str, seed: int, start: int, stop: int, fd: int) -> int:
    def send(code: bytes, index: int, kind: int = 0, seconds: float = 0.0, detail: dict | None = None) -> None:
        rec = _REC.pack(code, index, kind, seconds)
        if detail is not None:
            body = json.dumps(detail).encode()
            rec += _LEN.pack(len(body)) + body
        os.write(fd, rec)

    kinds = {k: i for i, k in enumerate(KINDS)}
    try:
        target = load_target(spec)
        target.setup()
    except Exception as exc:
        send(_SETUP, start, detail={"type": type(exc).__name__, "message": str(exc),
                                    "traceback": traceback.format_exc()})
        return 1
    perf = time.perf_counter
    for index in range(start, stop):
        try:
            case = _generate(target, seed, index)
        except Exception as exc:
            send(_GENERATOR, index, detail=_detail(exc, index, None, target))
            continue
        kind = kinds.get(case.kind, 0)
        send(_START, index, kind)
        t0 = perf()
        code, exc = _classify(target, case)
        elapsed = perf() - t0
        send(code, index, kind, elapsed, None if exc is None else _detail(exc, index, case, target))
    send(_DONE, stop)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dpaftg_ctrl.fuzzing.worker``: a worker, started by :func:`run_target`."""
    p = argparse.ArgumentParser(description="dpaftg fuzz worker (started by the supervisor)")
    p.add_argument("--target", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--start", type=int, required=True)
    p.add_argument("--stop", type=int, required=True)
    p.add_argument("--fd", type=int, required=True)
    p.add_argument("--memory-limit", type=int, default=MEMORY_LIMIT_BYTES)
    a = p.parse_args(argv)
    _limit_memory(a.memory_limit)
    try:
        return _worker(a.target, a.seed, a.start, a.stop, a.fd)
    finally:
        os.close(a.fd)


# -- the supervisor (the watchdog) ------------------------------------------------------------------------

class _Stream:
    """Records from a worker's pipe, parsed as they arrive."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = bytearray()
        self.eof = False

    def poll(self, wait_s: float) -> list[tuple[bytes, int, int, float, dict | None]]:
        ready, _, _ = select.select([self.fd], [], [], wait_s)
        if ready:
            chunk = os.read(self.fd, 1 << 16)
            if chunk:
                self.buf += chunk
            else:
                self.eof = True
        out = []
        while len(self.buf) >= _REC.size:
            code, index, kind, seconds = _REC.unpack_from(self.buf, 0)
            size = _REC.size
            detail = None
            if code in _DETAILED:
                if len(self.buf) < size + _LEN.size:
                    break
                (n,) = _LEN.unpack_from(self.buf, size)
                if len(self.buf) < size + _LEN.size + n:
                    break
                detail = json.loads(bytes(self.buf[size + _LEN.size:size + _LEN.size + n]))
                size += _LEN.size + n
            del self.buf[:size]
            out.append((code, index, kind, seconds, detail))
        return out


def _worker_env(pythonpath: Sequence[str]) -> dict[str, str]:
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join([*pythonpath, *filter(None, [env.get("PYTHONPATH")])])
    return env


def _defect(rep: TargetReport, detail: dict[str, Any]) -> None:
    if len(rep.defects) < KEEP_DEFECTS:
        rep.defects.append(detail)


def run_target(spec: str, cases: int, seed: int = 0, *, timeout_s: float = DEFAULT_TIMEOUT_S,
               pythonpath: Sequence[str] = (), memory_limit: int = MEMORY_LIMIT_BYTES,
               progress: Callable[[int], None] | None = None) -> TargetReport:
    """Run cases 0..cases-1 of ``spec`` (a target name or "module:attribute") under the watchdog."""
    if cases < 0 or seed < 0:
        raise ValueError(f"cases and seed must be >= 0 (got {cases}, {seed})")
    if not timeout_s > 0:
        raise ValueError(f"the watchdog timeout must be > 0 s, got {timeout_s}")
    probe = load_target(spec)  # a typo fails here, with the known names, before any worker starts
    ref = TARGETS.get(spec, spec)  # the worker gets the import path: it resolves nothing by name
    rep = TargetReport(spec, probe.description, " / ".join(t.__name__ for t in probe.documented), seed, cases,
                       timeout_s, by_kind=dict.fromkeys(KINDS, 0))
    t_begin = time.monotonic()
    env = _worker_env(pythonpath)
    start = 0
    while start < cases:
        start = _run_worker(ref, seed, start, cases, rep, timeout_s=timeout_s, memory_limit=memory_limit, env=env,
                            progress=progress)
    rep.wall_s = time.monotonic() - t_begin
    rep.by_kind = {k: v for k, v in rep.by_kind.items() if v}
    return rep


def _run_worker(spec: str, seed: int, start: int, stop: int, rep: TargetReport, *, timeout_s: float,
                memory_limit: int, env: dict[str, str], progress: Callable[[int], None] | None) -> int:
    """One worker from case ``start``; returns where the next worker must start (``stop`` when done)."""
    r, w = os.pipe()
    cmd = [sys.executable, "-m", "dpaftg_ctrl.fuzzing.worker", "--target", spec, "--seed", str(seed),
           "--start", str(start), "--stop", str(stop), "--fd", str(w), "--memory-limit", str(memory_limit)]
    with tempfile.TemporaryFile() as err:
        try:
            proc = subprocess.Popen(cmd, pass_fds=(w,), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=err, env=env)
        finally:
            os.close(w)
        stream = _Stream(r)
        spawned = time.monotonic()
        current: tuple[int, int] | None = None  # (index, kind) of the case running now
        started_at = 0.0
        next_start = start
        done = False
        try:
            while not stream.eof:
                for code, index, kind, seconds, detail in stream.poll(0.05):
                    now = time.monotonic()
                    if code == _START:
                        current, started_at = (index, kind), now
                        rep.by_kind[KINDS[kind]] = rep.by_kind.get(KINDS[kind], 0) + 1
                        continue
                    if code == _DONE:
                        done = True
                        continue
                    if code == _SETUP:
                        raise RuntimeError(f"fuzz target {spec} failed to start: {detail['type']}: "
                                           f"{detail['message']}\n{detail.get('traceback', '')}")
                    current = None
                    next_start = index + 1
                    if code == _GENERATOR:
                        rep.generator_errors += 1
                        _defect(rep, {**detail, "outcome": "generator_error"})
                        continue
                    rep.run += 1
                    rep.slowest_case_s = max(rep.slowest_case_s, seconds)
                    if code == _ACCEPTED:
                        rep.accepted += 1
                    elif code == _REFUSED:
                        rep.refused += 1
                    elif code == _CHECK:
                        rep.check_failures += 1
                        _defect(rep, {**detail, "outcome": "check_failure"})
                    else:
                        rep.exceptions += 1
                        rep.exception_types[detail["type"]] = rep.exception_types.get(detail["type"], 0) + 1
                        _defect(rep, {**detail, "outcome": "exception"})
                    if progress is not None:
                        progress(rep.run)
                now = time.monotonic()
                if current is not None and now - started_at > timeout_s:
                    proc.kill()
                    rep.hangs += 1
                    rep.run += 1
                    rep.hang_cases.append(current[0])
                    _defect(rep, {"index": current[0], "kind": KINDS[current[1]], "outcome": "hang",
                                  "type": "hang", "message": f"still running after {timeout_s:g} s: killed"})
                    next_start = current[0] + 1
                    break
                if current is None and next_start == start and now - spawned > STARTUP_TIMEOUT_S:
                    proc.kill()
                    raise RuntimeError(f"fuzz worker for {spec} sent nothing within {STARTUP_TIMEOUT_S} s")
        finally:
            os.close(r)
            rc = proc.wait()
        if done:
            return stop
        if current is not None and rep.hang_cases[-1:] != [current[0]]:  # died inside a case: a defect
            err.seek(0)
            tail = err.read().decode("utf-8", "replace")[-600:]
            rep.run += 1
            rep.exceptions += 1
            rep.exception_types["worker died"] = rep.exception_types.get("worker died", 0) + 1
            _defect(rep, {"index": current[0], "kind": KINDS[current[1]], "outcome": "exception",
                          "type": "worker died", "message": f"exit status {rc}: {tail}"})
            next_start = current[0] + 1
        rep.worker_restarts += 1
        if next_start == start and current is None:  # no progress at all: do not loop forever
            err.seek(0)
            raise RuntimeError(f"fuzz worker for {spec} exited ({rc}) without running a case: "
                               f"{err.read().decode('utf-8', 'replace')[-2000:]}")
        return next_start


def run_fuzz(targets: Sequence[str], cases: int, seed: int = 0, *, timeout_s: float = DEFAULT_TIMEOUT_S,
             pythonpath: Sequence[str] = ()) -> FuzzReport:
    return FuzzReport(seed, cases, [run_target(t, cases, seed, timeout_s=timeout_s, pythonpath=pythonpath)
                                    for t in targets])

