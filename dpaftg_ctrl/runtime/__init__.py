"""The two-rate runtime: planner at f_plan, control at f_ctrl, in lockstep simulation or in real time.

- :mod:`~dpaftg_ctrl.runtime.tick`: the control tick shared by every mode (``ControlCore``, ``TickInfo``).
- :mod:`~dpaftg_ctrl.runtime.episode`: what both runners share around it (``build_core``, ``EpisodeResult``).
- :mod:`~dpaftg_ctrl.runtime.shield`: the shield's protocols and the cell's default shield.
- :mod:`~dpaftg_ctrl.runtime.lockstep`: simulated lockstep (``LockstepRunner``).
- :mod:`~dpaftg_ctrl.runtime.realtime`: real time, planner on a thread or in another process over zenoh.
- :mod:`~dpaftg_ctrl.runtime.session`: an episode session of a simulated cell (``SimSession``).
- :mod:`~dpaftg_ctrl.runtime.plan_buffer`: the atomic, versioned plan buffer (zero-order hold).
"""

from dpaftg_ctrl.runtime.plan_buffer import PlanBuffer, PlanSlot
from dpaftg_ctrl.runtime.tick import ControlCore, TickInfo

__all__ = ["ControlCore", "PlanBuffer", "PlanSlot", "TickInfo"]
