"""The safety shield as the runtime sees it: a filter and a monitor behind two small protocols, never optional.

The core (``runtime.tick``) is given a :class:`Shield` and never imports the safety package: what it calls is
declared here. The cell's own shield, ``default_shield(cfg)``, is ``dpaftg_ctrl.safety``'s SafetyFilter and
SafetyMonitor, reached by reference (``dpaftg_ctrl.refs``) as the registry reaches drivers; a caller may give
its own objects with the same methods (tests, ``dpaftg replay``'s probe).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np

from dpaftg_ctrl.refs import Ref, resolve
from dpaftg_ctrl.types import FastObservation, SafetyEvent

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig

__all__ = ["SAFETY_FILTER", "SAFETY_MONITOR", "FilterOutcome", "SafetyFilterLike", "SafetyMonitorLike", "Shield",
           "ShieldUnavailableError", "default_shield", "shield_of"]

SAFETY_FILTER: Ref = "dpaftg_ctrl.safety:SafetyFilter.from_config"  # (cfg) -> the cell's QP safety filter
SAFETY_MONITOR: Ref = "dpaftg_ctrl.safety:SafetyMonitor.from_config"  # (cfg) -> the cell's safety monitor


class ShieldUnavailableError(RuntimeError):
    """No safety filter could be built: the runtime refuses to command anything without one."""


class FilterOutcome(Protocol):
    """What a filter call returns: the command per robot, whether it differs from the nominal one, the
    limits that were active (row names) and an event to report (a brake, a solver failure) or None."""

    @property
    def command(self) -> Mapping[str, np.ndarray]: ...

    @property
    def modified(self) -> bool: ...

    @property
    def active(self) -> tuple[str, ...]: ...

    @property
    def event(self) -> SafetyEvent | None: ...


class SafetyFilterLike(Protocol):
    """The filter of a shield. ``state_type(stamp=, q=, qd_prev=, wrenches=)`` builds the tick's state;
    ``reset()`` forgets the per-episode state (warm start, force filters, last command)."""

    state_type: type

    def filter(self, state: Any, nominal: Mapping[str, np.ndarray]) -> FilterOutcome: ...

    def reset(self) -> None: ...


class SafetyMonitorLike(Protocol):
    """The monitor of a shield: events for the filtered command of one tick; ``reset()`` restarts its
    tracking reference (a new episode)."""

    def check(self, obs: FastObservation, command: Mapping[str, np.ndarray]) -> Iterable[SafetyEvent]: ...

    def reset(self) -> None: ...


class Shield(NamedTuple):
    """The filter and the monitor one control core runs every tick."""

    filter: SafetyFilterLike
    monitor: SafetyMonitorLike

    def reset(self) -> None:
        """Per-episode state of both forgotten: a new episode is never judged by the last one's."""
        self.filter.reset()
        self.monitor.reset()


def _build(ref: Ref, cfg: CellConfig) -> Any:
    try:
        factory = resolve(ref)
    except ImportError as exc:
        raise ShieldUnavailableError(
            f"cell '{cfg.name}': the safety shield ({ref}) is not available ({exc}); the runtime never commands "
            "a robot unfiltered") from exc
    return factory(cfg)


def default_shield(cfg: CellConfig) -> Shield:
    """The cell's own shield: SafetyFilter and SafetyMonitor built from ``cfg``."""
    return Shield(_build(SAFETY_FILTER, cfg), _build(SAFETY_MONITOR, cfg))


def shield_of(cfg: CellConfig, safety_filter: SafetyFilterLike | None = None,
              monitor: SafetyMonitorLike | None = None) -> Shield:
    """A shield of the given parts, the cell's own for each part not given."""
    return Shield(safety_filter if safety_filter is not None else _build(SAFETY_FILTER, cfg),
                  monitor if monitor is not None else _build(SAFETY_MONITOR, cfg))
