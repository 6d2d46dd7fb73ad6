"""Runs a protocol's trials in the simulated cell on the sim engineer's episode runner (``dpaftg sim``'s
``SimSession`` over the LockstepRunner), scores each with ``dpaftg_ctrl.metrics`` and writes the results.

Before any trial, every entry's policy is loaded once (a missing or mismatched checkpoint fails here, with
nothing run). ``results.json`` is rewritten after every trial, so an interrupted run keeps what it finished;
``resume=True`` skips the trials already in it.

Every trial runs in a session of its own (a fresh cell, its clock from zero, the policy reset with the trial's
seed), so its result depends on nothing but the trial: that is what lets ``jobs=N`` spread the trials over N
worker processes and still give the rows of ``jobs=1``, in the same order.
"""

from __future__ import annotations

import json
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from dpaftg_ctrl.evaluation.protocol import EvalProtocol, Trial

__all__ = ["EvalRunner", "load_entry_policy", "write_json"]


def write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False))
    os.replace(tmp, path)


def load_entry_policy(spec: str, cell_cfg: Any, options: dict[str, Any]) -> Any:
    """A checkpoint directory (its ``config.json`` names the policy) through the registry; None for a policy
    name (the session builds it)."""
    from dpaftg_ctrl.registry import load_policy, policy_factory

    if not Path(spec).is_dir():
        policy_factory(spec)  # an unknown name fails now, before any trial
        return None
    return load_policy(spec, cell_cfg, **options)


class EvalRunner:
    def __init__(self, protocol: EvalProtocol, cell_path: str | Path, out: str | Path, *, quick: bool = False,
                 max_duration: float | None = None, resume: bool = False, progress: bool = True,
                 jobs: int = 1, overrides: Sequence[str] = ()) -> None:
        """``overrides``: ``--set KEY=VALUE`` items for the cell file, applied in every trial's session (and
        every worker's)."""
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs}")
        self.protocol, self.cell_path, self.out = protocol, str(cell_path), Path(out)
        self.quick, self.resume, self.progress, self.jobs = quick, resume, progress, jobs
        self.overrides = tuple(overrides)
        duration = protocol.quick.max_duration if quick else protocol.max_duration
        self.max_duration = float(max_duration) if max_duration is not None else float(duration)
        self.trials = protocol.trials(quick)

    def preflight(self) -> dict[str, Any]:
        """Load every entry's policy once (None: built by name per session)."""
        from dpaftg_ctrl.config import load_cell_config

        cfg = load_cell_config(self.cell_path, overrides=self.overrides)
        if cfg.simulation is None:
            raise ValueError(f"{self.cell_path}: not a simulated cell (no 'simulation' section)")
        policies: dict[str, Any] = {}
        for entry in dict.fromkeys(t.entry for t in self.trials):
            spec = self.protocol.spec_of(entry)
            try:
                policies[entry] = load_entry_policy(spec, cfg, dict(self.protocol.policy_options.get(entry, {})))
            except (ValueError, KeyError, OSError) as exc:
                raise ValueError(f"entry '{entry}' ({spec}): {exc}") from None
        return policies

    def _session(self, entry: str, shape: str, policy: Any) -> Any:
        from dpaftg_ctrl.cli.sim import SimSession

        spec = self.protocol.spec_of(entry)
        options = dict(self.protocol.policy_options.get(entry, {}))
        # a checkpoint policy was loaded once in preflight and is shared by the sessions of every shape
        return SimSession(self.cell_path, spec if policy is None else policy, shape, options,
                          planner_latency=self.protocol.planner_latency, overrides=self.overrides)

    def _row(self, trial: Trial, outcome: Any) -> dict[str, Any]:
        from dpaftg_ctrl.metrics import QualityThresholds, episode_metrics

        q = self.protocol.quality
        th = QualityThresholds(q.excellent_force, q.unsafe_force, q.max_brief_slips)
        row = episode_metrics(outcome.record, None, th)
        row["shape"] = trial.shape  # the protocol's name for it (a workpiece file reads as its path)
        row["wall_s"] = round(outcome.wall_s, 3)
        row["real_time_factor"] = round(outcome.record.time / outcome.wall_s, 3) if outcome.wall_s > 0 else None
        row["released"] = sum(1 for e in outcome.record.events if e.get("kind") == "bond_release")
        row.update({"entry": trial.entry, "policy": self.protocol.spec_of(trial.entry), "set": trial.set,
                    "trial": trial.index, "label": trial.label, "plans": outcome.result.plans})
        return row

    def run(self, on_trial: Callable[[Trial, dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
        from tqdm.auto import tqdm

        self.out.mkdir(parents=True, exist_ok=True)
        results_path = self.out / "results.json"
        rows: list[dict[str, Any]] = []
        if self.resume and results_path.is_file():
            keys = {t.key for t in self.trials}
            rows = [r for r in json.loads(results_path.read_text())
                    if (r.get("entry"), r.get("set"), r.get("shape"), r.get("seed")) in keys]
        done = {(r["entry"], r["set"], r["shape"], r["seed"]) for r in rows}
        todo = [t for t in self.trials if t.key not in done]
        bar = tqdm(total=len(self.trials), initial=len(self.trials) - len(todo), desc="eval", unit="trial",
                   disable=not self.progress, dynamic_ncols=True)
        try:
            for trial, row in self._rows(todo):
                rows.append(row)
                write_json(results_path, order_rows(rows, self.trials))
                bar.update(1)
                bar.set_postfix(entry=trial.entry, trial=f"{trial.set}/{trial.label}", outcome=row["outcome"])
                if on_trial is not None:
                    on_trial(trial, row)
        finally:
            bar.close()
        return order_rows(rows, self.trials)

    def run_trial(self, trial: Trial, policy: Any) -> dict[str, Any]:
        """One trial in a fresh session: its row of results.json."""
        session = self._session(trial.entry, trial.shape, policy)
        try:
            return self._row(trial, session.run(trial.seed, self.max_duration))
        finally:
            session.close()

    def _rows(self, todo: list[Trial]) -> Iterator[tuple[Trial, dict[str, Any]]]:
        if not todo:
            return
        if self.jobs == 1 or len(todo) == 1:
            policies = self.preflight()
            for trial in todo:
                yield trial, self.run_trial(trial, policies[trial.entry])
            return
        self.preflight()  # a bad entry is refused here, before any worker starts
        # spawn, not fork: each worker builds its own PyBullet client and torch state from scratch
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(self.jobs, len(todo)), initializer=_worker_init, initargs=(self,)) as pool:
            for trial, row in pool.imap_unordered(_worker_trial, todo):
                yield trial, row


_WORKER: dict[str, Any] = {}


def _worker_init(runner: EvalRunner) -> None:
    import torch

    torch.set_num_threads(1)  # N workers on N cores: one thread each, no oversubscription
    _WORKER["runner"] = runner
    _WORKER["policies"] = runner.preflight()


def _worker_trial(trial: Trial) -> tuple[Trial, dict[str, Any]]:
    runner: EvalRunner = _WORKER["runner"]
    return trial, runner.run_trial(trial, _WORKER["policies"][trial.entry])


def order_rows(rows: Sequence[dict[str, Any]], trials: Sequence[Trial]) -> list[dict[str, Any]]:
    rank = {t.key: i for i, t in enumerate(trials)}
    return sorted(rows, key=lambda r: rank.get((r["entry"], r["set"], r["shape"], r["seed"]), len(rank)))
