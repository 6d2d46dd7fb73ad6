"""Recording the scripted expert's demonstrations (``dpaftg collect``), in one process or in N workers.

Episode ``i`` of shape ``s`` (the ``k``-th shape given) has seed ``seed + 1000 k + i``; the store holds them in
that order. With ``jobs > 1`` each worker records whole episodes into its own store under ``OUT.parts/``
(a zarr store has one writer at a time here), and once every episode is recorded they are copied into OUT in
the order one process would have written them, their files as they are; then the parts are removed. A
killed run leaves its finished episodes in the parts (or, if it was copying, in OUT); ``resume`` counts both
as recorded, records the rest into parts and copies them all in order after what OUT holds, so that a
store only ever appended this way keeps the one-process order. Every episode runs in its own session,
so an episode's recording does not depend on which episodes ran before it in the same process (tested:
``jobs=2`` gives the streams of ``jobs=1``).
"""

from __future__ import annotations

import multiprocessing
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["CollectPlan", "collect"]

PARTS_SUFFIX = ".parts"


@dataclass(frozen=True)
class CollectPlan:
    """What to record: the cell, the draws, the expert's options and the simulation's disturbances."""

    cell: str
    shapes: tuple[str, ...]
    episodes_per_shape: int
    seed: int = 0
    max_duration: float = 40.0
    options: dict[str, Any] = field(default_factory=dict)  # the expert's (``--option``)
    simulation: dict[str, Any] | None = None  # the SimulationConfig keys set for every episode (DART, press)
    overrides: tuple[str, ...] = ()  # ``--set`` items for the cell file
    attrs: dict[str, Any] = field(default_factory=dict)  # recorded in every episode's attrs

    def draws(self) -> list[tuple[str, int]]:
        """Every (shape, seed), in the store's order."""
        return [(shape, self.seed + 1000 * k + i) for k, shape in enumerate(self.shapes)
                for i in range(self.episodes_per_shape)]


def record_episode(plan: CollectPlan, store: Any, shape: str, seed: int) -> dict[str, Any]:
    """One demonstration into ``store``, in a session of its own; its metrics."""
    from dpaftg_ctrl.metrics import episode_metrics
    from dpaftg_ctrl.runtime.session import SimSession

    session = SimSession(plan.cell, "expert", shape, dict(plan.options), simulation=plan.simulation,
                         overrides=list(plan.overrides))
    try:
        writer = store.create_episode({"shape": shape, "seed": seed, **plan.attrs})
        outcome = session.run(seed, plan.max_duration, recorder=writer)
        metrics = episode_metrics(outcome.record)
        writer.set_attrs(shape=shape, metrics=metrics, strategy=session.policy.strategy.to_dict(),
                         phase_names=list(session.policy.phase_names))
        return metrics
    finally:
        session.close()


def check_plan(plan: CollectPlan) -> None:
    """Open (and close) a session for each of the plan's shapes: a cell file, a simulation key, an expert option
    or a workpiece that is refused raises here, before the output store exists (InputError)."""
    from dpaftg_ctrl.runtime.session import SimSession

    for shape in plan.shapes:
        SimSession(plan.cell, "expert", shape, dict(plan.options), simulation=plan.simulation,
                   overrides=list(plan.overrides)).close()


def _recorded(store: Any) -> dict[tuple[str, int], str]:
    """(shape, seed) -> episode name of every complete episode of ``store``."""
    out = {}
    for name in store.episodes():
        attrs = store.read(name).attrs
        out[(attrs.get("shape"), attrs.get("seed"))] = name
    return out


def _parts(out: Path) -> Path:
    return out.with_name(out.name + PARTS_SUFFIX)


def _part_episodes(out: Path) -> dict[tuple[str, int], tuple[Any, str]]:
    """(shape, seed) -> (part store, episode name) of every complete episode in OUT's parts."""
    from dpaftg_ctrl.recording import EpisodeStore

    found: dict[tuple[str, int], tuple[Any, str]] = {}
    for path in sorted(_parts(out).glob("*.zarr")):
        part = EpisodeStore(path, mode="r")
        for key, name in _recorded(part).items():
            found.setdefault(key, (part, name))
    return found


def _gather(store: Any, out: Path, draws: Sequence[tuple[str, int]]) -> None:
    """Copy the parts' episodes that OUT lacks into it in the order of ``draws``, then remove the parts."""
    found, have = _part_episodes(out), set(_recorded(store))
    for key in draws:
        if key in found and key not in have:
            part, name = found[key]
            store.copy_episode(part, name, provenance=False)
    shutil.rmtree(_parts(out))


_WORKER: dict[str, Any] = {}


def _worker_init(plan: CollectPlan, parts_dir: str) -> None:
    import os

    import torch

    from dpaftg_ctrl.recording import EpisodeStore

    torch.set_num_threads(1)
    _WORKER["plan"] = plan
    _WORKER["store"] = EpisodeStore(Path(parts_dir) / f"part-{os.getpid()}.zarr", mode="a")


def _worker_episode(draw: tuple[str, int]) -> tuple[str, int, dict[str, Any]]:
    shape, seed = draw
    return shape, seed, record_episode(_WORKER["plan"], _WORKER["store"], shape, seed)


def collect(plan: CollectPlan, out: str | Path, *, jobs: int = 1, resume: bool = False,
            on_episode: Callable[[str, int, dict[str, Any] | None], None] | None = None) -> tuple[int, int]:
    """Record the plan's demonstrations into ``out``; returns (recorded now, already there). ``resume``: a
    (shape, seed) recorded whole before (in OUT, or in the parts a killed ``jobs > 1`` run left) is not
    recorded again. ``on_episode(shape, seed, metrics)`` after each (metrics None: already there)."""
    from dpaftg_ctrl.recording import EpisodeStore

    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    check_plan(plan)
    out = Path(out)
    store = EpisodeStore(out, mode="a")
    parts_dir = _parts(out)
    if parts_dir.exists() and not resume:
        shutil.rmtree(parts_dir)  # a killed run's, and this run starts afresh
    draws = plan.draws()
    have = (set(_recorded(store)) | set(_part_episodes(out))) if resume else set()
    todo = [d for d in draws if d not in have]
    note = on_episode or (lambda shape, seed, metrics: None)
    for shape, seed in draws:
        if (shape, seed) in have:
            note(shape, seed, None)
    if jobs == 1 and not parts_dir.exists():  # straight into the store, in order
        for shape, seed in todo:
            note(shape, seed, record_episode(plan, store, shape, seed))
        return len(todo), len(draws) - len(todo)
    parts_dir.mkdir(parents=True, exist_ok=True)
    if jobs == 1 or len(todo) <= 1:  # beside a killed run's parts, so that the gather puts them in order
        part = EpisodeStore(parts_dir / "part-main.zarr", mode="a")
        for shape, seed in todo:
            note(shape, seed, record_episode(plan, part, shape, seed))
    else:
        # spawn, not fork: each worker builds its own PyBullet client and torch state from scratch
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(jobs, len(todo)), initializer=_worker_init, initargs=(plan, str(parts_dir))) as pool:
            for shape, seed, metrics in pool.imap_unordered(_worker_episode, todo):
                note(shape, seed, metrics)
    _gather(store, out, draws)
    return len(todo), len(draws) - len(todo)
