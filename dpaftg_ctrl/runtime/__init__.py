"""The two-rate runtime: planner at f_plan, control at f_ctrl, in lockstep simulation or in real time.

- :mod:`~dpaftg_ctrl.runtime.tick`: the control tick shared by every mode (``ControlCore``, ``TickInfo``).
- :mod:`~dpaftg_ctrl.runtime.lockstep`: simulated lockstep (``LockstepRunner``, ``EpisodeResult``).
- :mod:`~dpaftg_ctrl.runtime.realtime`: real time, planner on a thread or in another process over zenoh.
- :mod:`~dpaftg_ctrl.runtime.plan_buffer`: the atomic, versioned plan buffer (zero-order hold).
"""

from dpaftg_ctrl.runtime.plan_buffer import PlanBuffer, PlanSlot
from dpaftg_ctrl.runtime.tick import ControlCore, TickInfo

__all__ = ["ControlCore", "PlanBuffer", "PlanSlot", "TickInfo"]
