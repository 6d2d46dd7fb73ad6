"""Safety shield: QP safety filter over joint-velocity commands, its limit classes, the safety monitor.

    from dpaftg_ctrl.safety import SafetyFilter, SafetyMonitor, FilterState, FilterResult
"""

from dpaftg_ctrl.safety.filter import FilterResult, FilterState, SafetyFilter

__all__ = ["FilterResult", "FilterState", "SafetyFilter", "SafetyMonitor"]


def __getattr__(name: str):  # the monitor module is added below; keep import cheap and cycle-free
    if name == "SafetyMonitor":
        from dpaftg_ctrl.safety.monitor import SafetyMonitor

        return SafetyMonitor
    raise AttributeError(name)
