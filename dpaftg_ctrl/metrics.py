"""The paper's evaluation metrics (its "Evaluation Metrics" section), as pure functions over episode records.

- Episode Completion: the terminal condition (sheet fully separated) reached without a safety abort.
- Peak force ||F||max: the largest 3-axis chisel force magnitude over the chiseling phases ("chiseling" and
  "simultaneous chiseling and peeling").
- Execution Quality 0-3: 3 stable, ||F||max < 30 N, no slip, no gouge; 2 at most one brief slip or
  30 <= ||F||max < 40 N; 1 completes but unsafe (repeated slips, the tool skidding off the edge, gouging,
  ||F||max >= 40 N); 0 a safety abort (joint limits, excessive force) or no completion.
- Task Success: completion and quality >= 2.
- Execution Speed: mean expert (human) time for the geometry / this trial's time.
- Outcome, the paper's failure table: success, unsafe completion, abort (with its cause); "incomplete" for a
  trial that ran out of time without an abort (an operator would have intervened).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "CHISELING_PHASES",
    "EpisodeRecord",
    "QualityThresholds",
    "abort_cause",
    "episode_metrics",
    "execution_quality",
    "execution_speed",
    "outcome",
    "peak_force",
    "summarize",
]

CHISELING_PHASES = ("chiseling", "chisel_and_peel")


@dataclass(frozen=True)
class QualityThresholds:
    excellent_force: float = 30.0  # N: ||F||max below this for quality 3
    unsafe_force: float = 40.0  # N: ||F||max at or above this is unsafe (quality 1)
    max_brief_slips: int = 1  # slips tolerated at quality 2


@dataclass
class EpisodeRecord:
    """What one trial leaves for scoring. ``force`` is (N, 3) chisel force (N), ``phase`` (N,) labels."""

    shape: str
    seed: int
    t: np.ndarray
    force: np.ndarray
    phase: np.ndarray
    phase_names: Sequence[str]
    completed: bool
    aborted: bool
    abort_reason: str = ""
    events: Sequence[Mapping[str, Any]] = field(default_factory=list)
    duration: float | None = None

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        self.force = np.asarray(self.force, dtype=np.float64).reshape(-1, 3)
        self.phase = np.asarray(self.phase, dtype=np.int64).reshape(-1)
        if not (len(self.t) == len(self.force) == len(self.phase)):
            raise ValueError(f"EpisodeRecord: t, force and phase differ in length "
                             f"({len(self.t)}, {len(self.force)}, {len(self.phase)})")

    @property
    def time(self) -> float:
        if self.duration is not None:
            return float(self.duration)
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0

    def count(self, kind: str) -> int:
        return sum(1 for e in self.events if e.get("kind") == kind)


def peak_force(rec: EpisodeRecord, phases: Sequence[str] = CHISELING_PHASES) -> float:
    """||F||max over the chiseling phases; over the whole episode when it has no phase labels."""
    ids = [i for i, name in enumerate(rec.phase_names) if name in phases]
    mask = np.isin(rec.phase, ids) if ids else np.ones(len(rec.phase), dtype=bool)
    if not np.any(mask):
        return 0.0
    norms = np.linalg.norm(rec.force[mask], axis=1)
    norms = norms[np.isfinite(norms)]
    return float(norms.max()) if norms.size else 0.0


def execution_quality(rec: EpisodeRecord, th: QualityThresholds = QualityThresholds()) -> int:
    if rec.aborted or not rec.completed:
        return 0
    peak = peak_force(rec)
    slips = rec.count("tool_slip") + rec.count("gripper_slip")
    if rec.count("gouge") > 0 or peak >= th.unsafe_force or slips > th.max_brief_slips:
        return 1
    if peak >= th.excellent_force or slips > 0:
        return 2
    return 3


def abort_cause(reason: str) -> str:
    """The failure-table cause of an abort from its reason (``"<SafetyEventKind value>: message"``)."""
    kind = reason.split(":", 1)[0].strip().lower()
    return {"force_abort": "excessive_force", "joint_limit": "joint_limit", "workspace": "workspace",
            "tracking_error": "tracking_error"}.get(kind, kind or "unknown")


def outcome(rec: EpisodeRecord, th: QualityThresholds = QualityThresholds()) -> str:
    if rec.aborted:
        return "abort"
    if not rec.completed:
        return "incomplete"
    return "success" if execution_quality(rec, th) >= 2 else "unsafe_completion"


def execution_speed(duration: float, reference: float | None) -> float | None:
    """T_reference / T_trial (the paper: mean human time for the geometry / the robot's time)."""
    if reference is None or not duration > 0:
        return None
    return float(reference / duration)


def episode_metrics(rec: EpisodeRecord, reference_time: float | None = None,
                    th: QualityThresholds = QualityThresholds()) -> dict[str, Any]:
    """One results.json entry."""
    q = execution_quality(rec, th)
    return {
        "shape": rec.shape, "seed": int(rec.seed), "completed": bool(rec.completed and not rec.aborted),
        "quality": q, "success": bool(rec.completed and not rec.aborted and q >= 2),
        "peak_force_n": round(peak_force(rec), 3), "duration_s": round(rec.time, 4),
        "speed": None if not rec.completed else _round(execution_speed(rec.time, reference_time)),
        "outcome": outcome(rec, th), "abort_reason": abort_cause(rec.abort_reason) if rec.aborted else "",
        "abort_detail": rec.abort_reason if rec.aborted else "",
        "slips": rec.count("tool_slip") + rec.count("gripper_slip"), "gouges": rec.count("gouge"),
    }


def _round(v: float | None) -> float | None:
    return None if v is None else round(v, 4)


def summarize(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The paper's aggregation: quality averaged over all trials (aborts 0); speed and peak force over
    completed trials only; the failure table's counts."""
    n = len(results)
    if n == 0:
        return {"trials": 0}
    done = [r for r in results if r["completed"]]
    speeds = [r["speed"] for r in done if r.get("speed") is not None]
    return {
        "trials": n,
        "completion": len(done) / n,
        "success": sum(bool(r["success"]) for r in results) / n,
        "mean_quality": float(np.mean([r["quality"] for r in results])),
        "mean_speed": float(np.mean(speeds)) if speeds else None,
        "mean_peak_force_n": float(np.mean([r["peak_force_n"] for r in done])) if done else None,
        "outcomes": {k: sum(r["outcome"] == k for r in results)
                     for k in ("success", "unsafe_completion", "abort", "incomplete")},
        "abort_causes": {c: sum(r.get("abort_reason") == c for r in results)
                         for c in sorted({r.get("abort_reason") for r in results if r.get("abort_reason")})},
    }
