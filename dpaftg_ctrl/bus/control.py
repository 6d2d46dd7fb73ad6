"""Assembly of the control node: a real-time runner fed by plans from the bus, publishing its telemetry.

By default (``bus.io_process``) the node's zenoh session lives in a :class:`~dpaftg_ctrl.bus.bridge.BusBridge`
process and the loop polls it once per tick; given a ``session`` instead, it subscribes in this process.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.bus.bridge import BusBridge, TickLayout
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.bus.nodes import RemotePlans
from dpaftg_ctrl.bus.telemetry import ControlTelemetry
from dpaftg_ctrl.policy import Policy
from dpaftg_ctrl.runtime.plan_buffer import PlanBuffer
from dpaftg_ctrl.runtime.realtime import RealtimeRunner
from dpaftg_ctrl.runtime.shield import SafetyFilterLike, SafetyMonitorLike

if TYPE_CHECKING:
    from dpaftg_ctrl.cell import Cell

__all__ = ["ControlNode"]


@dataclass
class ControlNode:
    runner: RealtimeRunner
    telemetry: ControlTelemetry | BusBridge
    plans: RemotePlans

    @classmethod
    def create(cls, cell: Cell, policy: Policy, session: Any = None, *, safety_filter: SafetyFilterLike | None = None,
               monitor: SafetyMonitorLike | None = None, recorder: Any = None, hold_on_plan_timeout: bool = True,
               listen: tuple[str, ...] | None = None, connect: tuple[str, ...] | None = None) -> ControlNode:
        """``session``: an open zenoh session to use in this process; None: a bridge process opens one (with
        ``listen`` / ``connect`` overriding the bus config's endpoints)."""
        cfg = cell.config
        keys = Keys(cfg.bus.key_prefix, cfg.name)
        telemetry: ControlTelemetry | BusBridge
        inbox = None
        if session is None:
            layout = TickLayout(tuple((name, r.dof) for name, r in cell.robots.items()), tuple(cell.force_sensors),
                                tuple(cell.grippers))
            prio = cfg.runtime.realtime_priority
            telemetry = BusBridge(cfg.bus, keys, layout, listen=listen, connect=connect,
                                  priority=None if prio is None else max(1, prio - 1))
        else:
            telemetry = ControlTelemetry(session, keys, list(cell.robots), list(cell.force_sensors),
                                         list(cell.grippers))
        buffer = PlanBuffer()
        runner = RealtimeRunner(cell, policy, safety_filter, monitor, mode="process", recorder=recorder,
                                telemetry=telemetry, plan_buffer=buffer, hold_on_plan_timeout=hold_on_plan_timeout)
        plans = RemotePlans(session, keys, buffer, cell.clock, plan_timeout=cfg.runtime.plan_timeout,
                            on_estop=runner.request_estop)
        if isinstance(telemetry, BusBridge):
            bridge = telemetry

            def inbox() -> int:
                return bridge.poll(plans)

        runner.inbox = inbox
        return cls(runner, telemetry, plans)

    def close(self) -> None:
        self.plans.close()
        self.telemetry.close()
