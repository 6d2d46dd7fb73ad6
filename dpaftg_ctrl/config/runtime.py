"""Two-rate runtime settings."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from dpaftg_ctrl.config.base import StrictModel

__all__ = ["RuntimeConfig"]


class RuntimeConfig(StrictModel):
    mode: Literal["lockstep", "thread", "process"] = "lockstep"
    plan_timeout: float = Field(0.6, gt=0, le=10.0, description="stop safely when the newest plan is older (s)")
    planner_latency: Annotated[float, Field(gt=0, le=10.0)] | None = Field(
        None, description="lockstep: fixed planner latency (s); None: the measured wall time of each call")
    telemetry: bool = True
    realtime_priority: int | None = Field(
        None, ge=1, le=99,
        description="real-time modes: SCHED_FIFO priority of the control thread while it runs (Linux; needs "
                    "CAP_SYS_NICE or an rtprio limit, otherwise the loop runs at normal priority with a note "
                    "in the log); None: never ask")
