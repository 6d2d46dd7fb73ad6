"""The safety shield as the runtime uses it: the cell's SafetyFilter and SafetyMonitor, never optional.

The runtime always filters. ``default_shield(cell)`` builds both from the cell config; a caller may pass its
own objects with the same methods (``filter(state, nominal)``, ``brake(state)``, ``check(obs, command)``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell import CellConfig

__all__ = ["ShieldUnavailableError", "default_shield", "filter_state_type"]


class ShieldUnavailableError(RuntimeError):
    """No safety filter could be built: the runtime refuses to command anything without one."""


def default_shield(cfg: CellConfig) -> tuple[Any, Any]:
    """(SafetyFilter.from_config(cfg), SafetyMonitor.from_config(cfg))."""
    try:
        from dpaftg_ctrl.safety import SafetyFilter, SafetyMonitor
    except ImportError as exc:
        raise ShieldUnavailableError(
            f"cell '{cfg.name}': the safety filter (dpaftg_ctrl.safety) is not available ({exc}); the runtime "
            "never commands a robot unfiltered") from exc
    return SafetyFilter.from_config(cfg), SafetyMonitor.from_config(cfg)


def default_monitor(cfg: CellConfig) -> Any:
    from dpaftg_ctrl.safety import SafetyMonitor

    return SafetyMonitor.from_config(cfg)


def filter_state_type(safety_filter: Any) -> Any:
    """The state class the filter takes: its own ``state_type`` if it names one, else safety's FilterState."""
    own = getattr(safety_filter, "state_type", None)
    return own if own is not None else _filter_state_class()


_FILTER_STATE: Any = None


def _filter_state_class() -> Any:
    global _FILTER_STATE
    if _FILTER_STATE is None:
        try:
            from dpaftg_ctrl.safety import FilterState
        except ImportError as exc:
            raise ShieldUnavailableError(f"dpaftg_ctrl.safety.FilterState is not available ({exc})") from exc
        _FILTER_STATE = FilterState
    return _FILTER_STATE
