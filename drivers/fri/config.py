"""Config of the KUKA FRI robot driver (type ``kuka_fri``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from dpaftg_ctrl.config.base import PositiveFloat
from dpaftg_ctrl.config.devices import RobotConfig

__all__ = ["KukaFriConfig"]


class KukaFriConfig(RobotConfig):
    type: Literal["kuka_fri"] = "kuka_fri"
    port: int = Field(30200, ge=1, le=65535, description="UDP port this FRI client listens on")
    bind_host: str = Field("0.0.0.0", description="local address to bind (the KONI interface)")
    controller_host: str | None = Field(None, description="accept datagrams only from this address (the "
                                                              "controller's KONI address; required to connect)")
    fri_version: Literal["1", "2.5", "2.7"] = "1"
    send_period_ms: PositiveFloat = Field(5.0, le=100, description="FRI send period set in the Sunrise app")
    watchdog_periods: PositiveFloat = Field(2.0, description="ramp to zero when the newest command is older "
                                                             "than this many control periods")
    stop_deceleration: PositiveFloat = Field(5.0, description="joint deceleration of stop ramps (rad/s^2)")
    receive_timeout: PositiveFloat = Field(0.1, description="connection lost after this silence (s)")
    max_acceleration: PositiveFloat = Field(10.0, description="joint acceleration limit of the command "
                                                              "integrator while tracking (rad/s^2)")
    min_quality: Literal["POOR", "FAIR", "GOOD", "EXCELLENT"] = Field(
        "FAIR", description="below this connection quality the command ramps to zero and an event is raised")
    joint_limit_margin: float = Field(0.01, ge=0, le=0.2, description="position commands stay this far (rad) "
                                                                      "inside the model's joint limits")
    reply_loop: Literal["process", "thread"] = Field(
        "process", description="where the loop that answers every datagram runs: its own process (own GIL, "
                               "the default) or a thread of the control process")
    reply_priority: int = Field(40, ge=0, le=99, description="SCHED_FIFO priority of the reply process where "
                                                             "permitted (0: normal scheduling)")
    reply_cpu: int | None = Field(None, ge=0, description="pin the reply process to this CPU (an isolated core)")
