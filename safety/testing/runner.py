"""Runs the shield's properties over many cases, deterministically for a seed, and replays counterexamples.

Case ``i`` of property ``P`` draws from ``default_rng([seed, crc32(P), i])``: the cases of one property do not
depend on which others run or how many cases they get, and a case can be redrawn alone. A property stops at
its first failure, which is written as a counterexample file.
"""

from __future__ import annotations

import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.safety.testing.counterexample import Counterexample, read_counterexample, write_counterexample
from dpaftg_ctrl.safety.testing.kit import ShieldKit
from dpaftg_ctrl.safety.testing.properties import (
    FallbackBrakes,
    FaultsBrake,
    FeasibleUnchanged,
    HardRows,
    Outcome,
    Property,
    ZeroStaysZero,
)
from dpaftg_ctrl.safety.testing.rollouts import (
    ArmDistanceRollouts,
    ContactRollouts,
    JointLimitRollouts,
    WorkspaceRollouts,
)
from dpaftg_ctrl.safety.testing.sampling import NumpySource

__all__ = ["BUILTIN_PROPERTIES", "PropertyResult", "VerifyReport", "assert_holds", "case_rng", "replay",
           "run_property", "shield_properties", "verify"]

BUILTIN_PROPERTIES: tuple[type[Property], ...] = (
    HardRows, FeasibleUnchanged, FallbackBrakes, ZeroStaysZero, FaultsBrake, JointLimitRollouts,
    WorkspaceRollouts, ArmDistanceRollouts, ContactRollouts)


def shield_properties(kit: ShieldKit) -> list[Property]:
    """The shield's own properties, then those each of the cell's user limits declares."""
    props: list[Property] = [cls() for cls in BUILTIN_PROPERTIES]
    for lim in kit.user_limits:
        props += list(lim.properties(kit))
    names = [p.name for p in props]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"properties declared twice: {dup}")
    return props


def case_rng(seed: int, name: str, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode("utf-8")), int(index)])


@dataclass
class PropertyResult:
    name: str
    summary: str
    unit: str
    tolerance: float
    cases: int = 0
    vacuous: int = 0  # cases whose precondition the draw could not meet (counted in cases, checked nothing)
    passed: bool = True
    not_applicable: str | None = None
    elapsed_s: float = 0.0
    margins: dict[str, float] = field(default_factory=dict)  # limit -> worst margin over the cases
    failure: dict[str, Any] | None = None  # limit, message, index, counterexample


@dataclass
class VerifyReport:
    cell: str
    cell_path: str
    digest: str
    seed: int
    cases: int
    control_hz: float
    user_limits: list[str]
    properties: list[PropertyResult]
    elapsed_s: float = 0.0

    @property
    def passed(self) -> bool:
        return all(p.passed for p in self.properties)


@dataclass
class _Chunk:
    """Cases ``start`` .. of one property: per case its margins and whether it was vacuous; the first failure."""

    start: int
    margins: list[dict[str, float]] = field(default_factory=list)
    vacuous: list[bool] = field(default_factory=list)
    failure: tuple[int, Any, dict[str, Any]] | None = None  # (index, Failure, case)


def _run_chunk(kit: ShieldKit, prop: Property, seed: int, start: int, stop: int) -> _Chunk:
    chunk = _Chunk(start)
    for i in range(start, stop):
        case = prop.draw(kit, NumpySource(case_rng(seed, prop.name, i)))
        outcome = prop.check(kit, case)
        chunk.margins.append(outcome.margins)
        chunk.vacuous.append(outcome.vacuous)
        if outcome.failure is not None:
            chunk.failure = (i, outcome.failure, case)
            break
    return chunk


_WORKER: dict[str, Any] = {}


def _init_worker(text: str, path: str) -> None:
    kit = ShieldKit.from_text(text, path)
    _WORKER["kit"], _WORKER["props"] = kit, {p.name: p for p in shield_properties(kit)}


def _worker_chunk(name: str, seed: int, start: int, stop: int) -> _Chunk:
    return _run_chunk(_WORKER["kit"], _WORKER["props"][name], seed, start, stop)


CHUNK = 100


def run_property(kit: ShieldKit, prop: Property, cases: int, seed: int, *, report_dir: Path | None = None,
                 progress: bool = False, pool: Any = None) -> PropertyResult:
    """``cases`` cases of ``prop`` (in chunks, on ``pool``'s processes if given); the result is the same for any
    pool: cases are merged in index order up to the first failure, as if run one after another."""
    from tqdm import tqdm

    result = PropertyResult(prop.name, prop.summary, prop.unit, prop.tolerance)
    reason = prop.not_applicable(kit)
    if reason is not None:
        result.not_applicable = reason
        return result
    start = time.perf_counter()
    bounds = [(i, min(i + CHUNK, cases)) for i in range(0, cases, CHUNK)]
    chunks: list[_Chunk] = []
    with tqdm(total=cases, desc=f"{prop.name:<26}", unit="case", disable=not progress, file=sys.stderr,
              mininterval=0.5, dynamic_ncols=True) as bar:
        if pool is None:
            for a, b in bounds:
                chunks.append(_run_chunk(kit, prop, seed, a, b))
                bar.update(len(chunks[-1].margins))
                if chunks[-1].failure is not None:
                    break
        else:
            futures = [pool.submit(_worker_chunk, prop.name, seed, a, b) for a, b in bounds]
            first_failure = cases
            for future, (a, _) in zip(futures, bounds, strict=True):
                if a > first_failure:
                    future.cancel()
                    continue
                chunk = future.result()
                chunks.append(chunk)
                bar.update(len(chunk.margins))
                if chunk.failure is not None:
                    first_failure = min(first_failure, chunk.failure[0])
    for chunk in sorted(chunks, key=lambda c: c.start):
        for margins, vacuous in zip(chunk.margins, chunk.vacuous, strict=True):
            result.cases += 1
            result.vacuous += vacuous
            for limit, margin in margins.items():
                result.margins[limit] = min(result.margins.get(limit, np.inf), margin)
        if chunk.failure is not None:
            index, failure, case = chunk.failure
            result.passed = False
            result.failure = {"limit": failure.limit, "message": failure.message, "index": index}
            if report_dir is not None:
                path = report_dir / "counterexamples" / f"{prop.name}-{index}.json"
                write_counterexample(path, Counterexample(prop.name, failure.limit, failure.message, seed, index,
                                                          kit.path, kit.text, case))
                result.failure["counterexample"] = str(path)
            break
    result.elapsed_s = time.perf_counter() - start
    return result


def verify(kit: ShieldKit, cases: int, seed: int = 0, *, report_dir: Path | None = None,
           only: Sequence[str] | None = None, progress: bool = False, jobs: int = 1) -> VerifyReport:
    """Every property (or those named in ``only``) over ``cases`` cases each; ``jobs`` > 1 runs chunks of cases
    in that many processes (each builds the shield from the cell's text), with the same result."""
    start = time.perf_counter()
    props = shield_properties(kit)
    if only:
        unknown = sorted(set(only) - {p.name for p in props})
        if unknown:
            raise ValueError(f"unknown properties {unknown}; known: {[p.name for p in props]}")
        props = [p for p in props if p.name in only]
    if jobs > 1 and kit.text is not None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker,
                                 initargs=(kit.text, kit.path)) as pool:
            results = [run_property(kit, p, cases, seed, report_dir=report_dir, progress=progress, pool=pool)
                       for p in props]
    else:
        results = [run_property(kit, p, cases, seed, report_dir=report_dir, progress=progress) for p in props]
    return VerifyReport(kit.cell.name, kit.path, kit.digest, seed, cases, float(kit.cell.rates.control_hz),
                        [f"{lim.type_name or type(lim).__name__}: {lim.name}" for lim in kit.user_limits], results,
                        time.perf_counter() - start)


def assert_holds(kit: ShieldKit, *names: str, cases: int = 200, seed: int = 0) -> VerifyReport:
    """``verify`` the named properties (all where none are named) and fail, in words, where one does not hold:
    the property, the limit, the case and what went wrong (for a user's own tests)."""
    report = verify(kit, cases, seed, only=list(names) or None)
    failed = [p for p in report.properties if not p.passed]
    if failed:
        lines = [f"{p.name}: limit {p.failure['limit']}, case {p.failure['index']} (seed {seed}): "
                 f"{p.failure['message']}" for p in failed if p.failure]
        raise AssertionError("shield properties do not hold:\n  " + "\n  ".join(lines))
    return report


def replay(path: str | Path) -> tuple[Counterexample, Outcome]:
    """Run a counterexample file's case again on the cell it embeds; returns it and the new outcome."""
    ce = read_counterexample(path)
    kit = ShieldKit.from_text(ce.cell_text, ce.cell_path) if ce.cell_text is not None else \
        ShieldKit.from_path(ce.cell_path)
    prop = next((p for p in shield_properties(kit) if p.name == ce.property), None)
    if prop is None:
        raise ValueError(f"{path}: the cell has no property '{ce.property}'")
    return ce, prop.check(kit, ce.case)
