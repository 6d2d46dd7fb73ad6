"""The evaluation protocol file (``configs/eval/*.yaml``): which policies, which shapes, how many trials, which
seeds, and how the tables group the entries.

Every entry is ``name: checkpoint-directory`` or ``name: expert`` (any registered policy name works). Trial
seeds are fixed by the protocol (``seed + 1000 * shape index + trial``, the shape index counted over the
in-distribution then the zero-shot shapes), so every method meets the same draws of bond strengths and
workpiece pose: the comparison is paired.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field, ValidationInfo, field_validator, model_validator

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel, validate_source
from dpaftg_ctrl.config.yaml_source import load_yaml, parse_yaml

__all__ = ["EvalProtocol", "QualityConfig", "ShapeSet", "Trial", "load_protocol", "parse_protocol"]

SETS = ("in_distribution", "zero_shot")


class ShapeSet(StrictModel):
    shapes: tuple[str, ...] = Field(min_length=1, description="built-in shape names or workpiece YAML files")
    trials_per_shape: int = Field(5, ge=1)
    entry_trials: dict[str, int] = Field(default_factory=dict, description="entry -> its own trials per shape "
                                         "(e.g. more for the two methods the comparison hinges on)")

    @field_validator("entry_trials")
    @classmethod
    def _positive(cls, v: dict[str, int]) -> dict[str, int]:
        bad = {k: n for k, n in v.items() if n < 1}
        if bad:
            raise ValueError(f"trials per shape must be at least 1: {bad}")
        return v

    def trials_of(self, entry: str) -> int:
        return self.entry_trials.get(entry, self.trials_per_shape)


class QualityConfig(StrictModel):
    """The Execution Quality force thresholds (the paper: 30 N and 40 N) and the slips tolerated at quality 2."""

    excellent_force: PositiveFloat = 30.0
    unsafe_force: PositiveFloat = 40.0
    max_brief_slips: int = Field(1, ge=0)

    @model_validator(mode="after")
    def _order(self) -> QualityConfig:
        if self.unsafe_force < self.excellent_force:
            raise ValueError("unsafe_force must be >= excellent_force")
        return self


class QuickConfig(StrictModel):
    """``--quick``: a smoke run with a few short trials, same code path."""

    in_distribution: tuple[str, ...] = ("square",)
    zero_shot: tuple[str, ...] = ("hexagon",)
    trials_per_shape: int = Field(1, ge=1)
    max_duration: PositiveFloat = 8.0


class Trial(StrictModel):
    entry: str
    set: str
    shape: str
    index: int  # 0-based within (entry, set, shape)
    seed: int

    @property
    def label(self) -> str:
        """The paper's trial label: Sq-1, Ci-2, ..."""
        stem = Path(self.shape).stem
        return f"{stem[:2].capitalize()}-{self.index + 1}"

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.entry, self.set, self.shape, self.seed)


class EvalProtocol(StrictModel):
    name: str = "paper"
    cell: str | None = Field(None, description="cell YAML (the command's --cell overrides)")
    seed: int = Field(100, description="base seed of the trials")
    max_duration: PositiveFloat = Field(40.0, description="simulated seconds before a trial counts as incomplete")
    planner_latency: PositiveFloat | None = Field(None, description="None: the cell's (or the measured) latency")
    methods: dict[str, str] = Field(min_length=1, description="Table 2 rows: name -> checkpoint dir or 'expert'")
    ablations: dict[str, str] = Field(default_factory=dict, description="Table 3 rows below the full method")
    # after the entries, so that their validators can check the names of entry_trials
    in_distribution: ShapeSet = Field(default_factory=lambda: ShapeSet(shapes=("square", "circle", "octagon")))
    zero_shot: ShapeSet = Field(default_factory=lambda: ShapeSet(shapes=("hexagon", "triangle")))
    full_method: str | None = Field(None, description="the method the ablations are of (first ablation row)")
    ours: str | None = Field(None, description="left side of the per-trial table (default: first method)")
    rival: str | None = Field(None, description="right side of the per-trial table (default: second method)")
    zero_shot_entries: tuple[str, ...] | None = Field(None, description="entries run zero-shot; None: methods")
    policy_options: dict[str, dict[str, Any]] = Field(default_factory=dict, description="entry -> load options")
    reference_times: dict[str, PositiveFloat] = Field(
        default_factory=dict, description="T_human per shape (s) for Execution Speed, a workpiece file by its "
                                          "path or its stem; else the reference policy's")
    reference_policy: str | None = Field("expert", description="policy whose mean completed time per shape is "
                                                               "the speed reference where reference_times has none")
    quality: QualityConfig = Field(default_factory=QualityConfig)
    quick: QuickConfig = Field(default_factory=QuickConfig)

    @field_validator("ablations")
    @classmethod
    def _distinct(cls, v: dict[str, str], info: ValidationInfo) -> dict[str, str]:
        clash = sorted(set(v) & set(info.data.get("methods", {})))
        if clash:
            raise ValueError(f"entries named both as method and ablation: {clash}")
        return v

    @field_validator("in_distribution", "zero_shot")
    @classmethod
    def _trial_entries_known(cls, v: ShapeSet, info: ValidationInfo) -> ShapeSet:
        entries = {**info.data.get("methods", {}), **info.data.get("ablations", {})}
        unknown = [n for n in v.entry_trials if n not in entries]
        if unknown:
            raise ValueError(f"entry_trials names {unknown}, not entries of this protocol ({list(entries)})")
        return v

    @field_validator("full_method", "ours", "rival")
    @classmethod
    def _a_method(cls, v: str | None, info: ValidationInfo) -> str | None:
        methods = info.data.get("methods", {})
        if v is not None and v not in methods:
            raise ValueError(f"{info.field_name} '{v}' is not one of the methods {list(methods)}")
        return v

    @field_validator("zero_shot_entries", "policy_options")
    @classmethod
    def _entries_known(cls, v: Any, info: ValidationInfo) -> Any:
        entries = {**info.data.get("methods", {}), **info.data.get("ablations", {})}
        unknown = [n for n in (v or ()) if n not in entries]
        if unknown:
            raise ValueError(f"{unknown} are not entries of this protocol ({list(entries)})")
        return v

    @property
    def entries(self) -> dict[str, str]:
        return {**self.methods, **self.ablations}

    def spec_of(self, entry: str) -> str:
        """The checkpoint directory or policy name an entry (or the reference run) runs."""
        if entry in self.entries:
            return self.entries[entry]
        if entry == self.reference_entry_name():
            assert self.reference_policy is not None
            return self.reference_policy
        raise KeyError(f"no entry '{entry}' in protocol '{self.name}'")

    @property
    def ours_name(self) -> str:
        return self.ours or next(iter(self.methods))

    @property
    def rival_name(self) -> str | None:
        if self.rival is not None:
            return self.rival
        others = [m for m in self.methods if m != self.ours_name]
        return others[0] if others else None

    @property
    def full_name(self) -> str:
        return self.full_method or self.ours_name

    @property
    def reference_entries(self) -> list[str]:
        """Entries whose completed times are the speed reference (those running the reference policy)."""
        return [n for n, spec in self.entries.items() if spec == self.reference_policy]

    def reference_time_of(self, shape: str) -> float | None:
        """``reference_times``' figure for ``shape``: its own key, or, for a workpiece file, the file's stem
        (``triangle_edge_aligned`` for ``configs/workpieces/triangle_edge_aligned.yaml``)."""
        if shape in self.reference_times:
            return float(self.reference_times[shape])
        path = Path(shape)
        if path.suffix in (".yaml", ".yml") and path.stem in self.reference_times:
            return float(self.reference_times[path.stem])
        return None

    def reference_entry_name(self) -> str | None:
        """A reference run to add (named ``reference:<policy>``) when no entry runs the reference policy."""
        if self.reference_policy is None or self.reference_entries:
            return None
        return f"reference:{self.reference_policy}"

    def shape_sets(self, quick: bool = False) -> dict[str, tuple[tuple[str, ...], int]]:
        """set -> (shapes, the default trials per shape)."""
        if quick:
            q = self.quick
            return {"in_distribution": (q.in_distribution, q.trials_per_shape), "zero_shot": (q.zero_shot,
                                                                                             q.trials_per_shape)}
        return {"in_distribution": (self.in_distribution.shapes, self.in_distribution.trials_per_shape),
                "zero_shot": (self.zero_shot.shapes, self.zero_shot.trials_per_shape)}

    def trials_per_shape(self, set_name: str, entry: str, quick: bool = False) -> int:
        """The trials ``entry`` runs on each shape of ``set_name`` (``--quick``: the quick section's count)."""
        if quick:
            return self.quick.trials_per_shape
        shape_set = self.in_distribution if set_name == "in_distribution" else self.zero_shot
        return shape_set.trials_of(entry)

    def all_shapes(self, quick: bool = False) -> list[str]:
        """Every shape, in-distribution first: a shape's index here fixes its seeds."""
        out: list[str] = []
        for shapes, _ in self.shape_sets(quick).values():
            out += [s for s in shapes if s not in out]
        return out

    def seed_of(self, shape: str, index: int, quick: bool = False) -> int:
        """The seed of trial ``index`` on ``shape``, whatever the entry: the pairing of the comparison. An entry
        with more trials on a shape runs further seeds; its first ones are those of every other entry."""
        return self.seed + 1000 * self.all_shapes(quick).index(shape) + index

    def trials(self, quick: bool = False) -> list[Trial]:
        """Every trial of the protocol, entries in order (then a reference run if one is needed for the speed
        metric); the same seeds for every entry (trial i on a shape has seed ``seed_of(shape, i)``)."""
        sets = self.shape_sets(quick)
        zs_entries = set(self.zero_shot_entries if self.zero_shot_entries is not None else self.methods)
        ref = self.reference_entry_name()
        if ref is not None:
            zs_entries.add(ref)
        out: list[Trial] = []
        for entry in [*self.entries, *([ref] if ref else [])]:
            for set_name, (shapes, _) in sets.items():
                if set_name == "zero_shot" and entry not in zs_entries:
                    continue
                if ref is not None and entry == ref and all(self.reference_time_of(s) is not None for s in shapes):
                    continue
                n = self.trials_per_shape(set_name, entry, quick)
                for shape in shapes:
                    out += [Trial(entry=entry, set=set_name, shape=shape, index=i, seed=self.seed_of(shape, i, quick))
                            for i in range(n)]
        return out


def load_protocol(path: str | Path) -> EvalProtocol:
    """Load and validate a protocol YAML; a fault is reported with file, line and key path."""
    return validate_source(EvalProtocol, load_yaml(path))


def parse_protocol(text: str, file: str = "<string>") -> EvalProtocol:
    return validate_source(EvalProtocol, parse_yaml(text, file))
