"""Safety shield: QP safety filter over joint-velocity commands, its limit classes, the safety monitor.

    from dpaftg_ctrl.safety import SafetyFilter, SafetyMonitor, FilterState, FilterResult
"""

from dpaftg_ctrl.safety.filter import FilterResult, FilterState, SafetyFilter
from dpaftg_ctrl.safety.monitor import SafetyMonitor

__all__ = ["FilterResult", "FilterState", "SafetyFilter", "SafetyMonitor"]
