"""Runs a protocol's trials in the simulated cell on the sim engineer's episode runner (``dpaftg sim``'s
``SimSession`` over the LockstepRunner), scores each with ``dpaftg_ctrl.metrics`` and writes the results.

Before any trial, every entry's policy is loaded once (a missing or mismatched checkpoint fails here, with
nothing run). Each finished trial is written at once to a file of its own, ``OUT/trials/<entry>/<set>-<shape>-
<seed>.json`` (written to a temporary name and renamed, so a killed run leaves whole files or none): a run
restarted with the same arguments (``resume=True``, the default) skips every trial whose file is there and was
made by the same policy files and settings (``trial_fingerprint``: the checkpoint's bytes, the cell, the trial
length, the planner latency, the quality thresholds); ``resume=False`` removes the old trial files first.

Every trial runs in a session of its own (a fresh cell, its clock from zero, the policy reset with the trial's
seed), so its result depends on nothing but the trial: that is what lets ``jobs=N`` spread the trials over N
worker processes and still give the rows of ``jobs=1``, in the same order.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing
import os
import re
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.evaluation.protocol import EvalProtocol, Trial

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig
    from dpaftg_ctrl.policy import Policy

__all__ = ["EvalRunner", "load_entry_policy", "load_trial_rows", "one_torch_thread", "trial_file", "write_json"]

TRIALS_DIR = "trials"


def write_json(path: Path, data: Any) -> None:
    """Atomically: a temporary file in the same directory, then renamed over ``path``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False))
    os.replace(tmp, path)


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """torch on one intra-op thread for the block (where torch is installed), as in every worker of ``jobs=N``.

    Why: the trials of ``jobs=1`` then compute exactly as those of ``jobs=N`` (a parallel reduction may sum in
    another order), and on a loaded 2-core machine two spinning OpenMP threads made the learned planner ~14x
    dearer per CPU second (measured: 86 s against 6 s of CPU for 6 simulated seconds of the shipped DPA-FTG)."""
    try:
        import torch
    except ImportError:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _slug(name: str) -> str:
    """A file-system name for an entry: readable, plus a short hash so that distinct names never collide."""
    text = re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") or "entry"
    return f"{text}-{hashlib.sha1(name.encode()).hexdigest()[:6]}"


def trial_file(out: str | Path, trial: Trial) -> Path:
    """Where a trial's result lives: one JSON file per trial."""
    return Path(out) / TRIALS_DIR / _slug(trial.entry) / f"{trial.set}-{Path(trial.shape).stem}-{trial.seed}.json"


def _checkpoint_dir(spec: str) -> Path | None:
    """The checkpoint directory an entry loads: the path given, or the shipped checkpoint of a policy name."""
    if Path(spec).is_dir():
        return Path(spec)
    import importlib

    try:  # through its module name, as the registry reaches policies (the core imports no policy code)
        shipped = importlib.import_module("dpaftg_ctrl.policies.shipped")
    except ImportError:
        return None
    path = Path(shipped.SHIPPED_DIR) / spec
    return path if (path / "config.json").is_file() else None


def _files_digest(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in path.iterdir() if p.is_file() and p.suffix in (".json", ".safetensors")):
        h.update(f.name.encode())
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def load_trial_rows(out: str | Path, trials: Sequence[Trial],
                    fingerprints: dict[str, dict[str, Any]] | None = None) -> dict[tuple[str, str, str, int], Any]:
    """The rows of the trials that have a file under ``out`` (and, with ``fingerprints``, whose file was made
    with the entry's fingerprint); unreadable files are ignored (the trial runs again)."""
    rows = {}
    for t in trials:
        path = trial_file(out, t)
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        row = doc.get("row") if isinstance(doc, dict) else None
        if not isinstance(row, dict) or (row.get("entry"), row.get("set"), row.get("shape"), row.get("seed")) != t.key:
            continue
        if fingerprints is not None and doc.get("fingerprint") != fingerprints.get(t.entry):
            continue
        rows[t.key] = row
    return rows


def load_entry_policy(spec: str, cfg: CellConfig, options: dict[str, Any]) -> Policy | None:
    """A checkpoint directory (its ``config.json`` names the policy) through the registry; None for a policy
    name (the session builds it)."""
    from dpaftg_ctrl.policy_registry import load_policy, policy_factory

    if not Path(spec).is_dir():
        policy_factory(spec)  # an unknown name fails now, before any trial
        return None
    return load_policy(spec, cfg, **options)


class EvalRunner:
    def __init__(self, protocol: EvalProtocol, cell_path: str | Path, out: str | Path, *, quick: bool = False,
                 max_duration: float | None = None, resume: bool = True, progress: bool = True,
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
        self.resumed = 0  # trials taken from their files by the last run()
        self._policies: dict[str, Any] | None = None

    def __getstate__(self) -> dict[str, Any]:
        """Sent to the spawned workers without the loaded policies: each worker loads its own."""
        return {**self.__dict__, "_policies": None}

    def trial_fingerprint(self, entry: str) -> dict[str, Any]:
        """What a trial's result depends on besides its seed: a trial file with another fingerprint is stale."""
        spec = self.protocol.spec_of(entry)
        ckpt = _checkpoint_dir(spec)
        return {"policy": spec, "checkpoint_sha256": _files_digest(ckpt) if ckpt is not None else None,
                "policy_options": self.protocol.policy_options.get(entry, {}), "cell": self.cell_path,
                "max_duration": self.max_duration, "planner_latency": self.protocol.planner_latency,
                "quality": self.protocol.quality.model_dump(), "overrides": list(self.overrides)}

    def preflight(self) -> dict[str, Any]:
        """Load every entry's policy once (None: built by name per session); kept for the run that follows."""
        from dpaftg_ctrl.config import load_cell_config

        if self._policies is not None:
            return self._policies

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
        self._policies = policies
        return policies

    def _session(self, entry: str, shape: str, policy: Any) -> Any:
        from dpaftg_ctrl.runtime.session import SimSession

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
        """Run the trials without a valid file (every trial with ``resume=False``); every trial's row, in the
        protocol's order."""
        import shutil

        from tqdm.auto import tqdm

        self.out.mkdir(parents=True, exist_ok=True)
        fingerprints = {e: self.trial_fingerprint(e) for e in dict.fromkeys(t.entry for t in self.trials)}
        if not self.resume and (self.out / TRIALS_DIR).is_dir():
            shutil.rmtree(self.out / TRIALS_DIR)
        done = load_trial_rows(self.out, self.trials, fingerprints) if self.resume else {}
        rows: list[dict[str, Any]] = list(done.values())
        todo = [t for t in self.trials if t.key not in done]
        self.resumed = len(done)
        bar = tqdm(total=len(self.trials), initial=len(done), desc="eval", unit="trial",
                   disable=not self.progress, dynamic_ncols=True)
        try:
            for trial, row in self._rows(todo):
                path = trial_file(self.out, trial)
                path.parent.mkdir(parents=True, exist_ok=True)
                write_json(path, {"row": row, "fingerprint": fingerprints[trial.entry]})
                rows.append(row)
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
            with one_torch_thread():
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
