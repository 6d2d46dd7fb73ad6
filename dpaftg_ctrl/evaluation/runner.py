"""Runs a protocol's trials in the simulated cell on the sim engineer's episode runner (``dpaftg sim``'s
``SimSession`` over the LockstepRunner), scores each with ``dpaftg_ctrl.metrics`` and writes the results.

Before any trial, every entry's policy is loaded once (a missing or mismatched checkpoint fails here, with
nothing run). ``results.json`` is rewritten after every trial, so an interrupted run keeps what it finished;
``resume=True`` skips the trials already in it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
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
                 max_duration: float | None = None, resume: bool = False, progress: bool = True) -> None:
        self.protocol, self.cell_path, self.out = protocol, str(cell_path), Path(out)
        self.quick, self.resume, self.progress = quick, resume, progress
        duration = protocol.quick.max_duration if quick else protocol.max_duration
        self.max_duration = float(max_duration) if max_duration is not None else float(duration)
        self.trials = protocol.trials(quick)

    def preflight(self) -> dict[str, Any]:
        """Load every entry's policy once (None: built by name per session)."""
        from dpaftg_ctrl.config import load_cell_config

        cfg = load_cell_config(self.cell_path)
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
                          planner_latency=self.protocol.planner_latency)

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
        policies = self.preflight() if todo else {}
        bar = tqdm(total=len(self.trials), initial=len(self.trials) - len(todo), desc="eval", unit="trial",
                   disable=not self.progress, dynamic_ncols=True)
        session, current = None, None
        try:
            for trial in todo:
                if (trial.entry, trial.shape) != current:
                    if session is not None:
                        session.close()
                    session, current = self._session(trial.entry, trial.shape, policies[trial.entry]), (
                        trial.entry, trial.shape)
                outcome = session.run(trial.seed, self.max_duration)
                row = self._row(trial, outcome)
                rows.append(row)
                write_json(results_path, rows)
                bar.update(1)
                bar.set_postfix(entry=trial.entry, trial=f"{trial.set}/{trial.label}", outcome=row["outcome"])
                if on_trial is not None:
                    on_trial(trial, row)
        finally:
            bar.close()
            if session is not None:
                session.close()
        return order_rows(rows, self.trials)


def order_rows(rows: Sequence[dict[str, Any]], trials: Sequence[Trial]) -> list[dict[str, Any]]:
    rank = {t.key: i for i, t in enumerate(trials)}
    return sorted(rows, key=lambda r: rank.get((r["entry"], r["set"], r["shape"], r["seed"]), len(rank)))
