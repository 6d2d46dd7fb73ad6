"""Data sheets of the robot kinds a cell may declare: the physical envelope no config may exceed.

A robot model (URDF) may be more conservative than its kind's data sheet, never less; the shield's
acceleration limit may not exceed the kind's bound. Figures: KUKA LBR iiwa 7 R800 specification (axis ranges
and maximum axis speeds, as printed in KUKA's data sheet). KUKA publishes no joint acceleration for the iiwa:
the bound here is the project's (twice the FRI driver's default command limit of 10 rad/s^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["DATASHEETS", "RobotDatasheet"]


@dataclass(frozen=True)
class RobotDatasheet:
    kind: str
    q_max_deg: tuple[float, ...]  # symmetric axis ranges, +- degrees
    qd_max_deg_s: tuple[float, ...]  # maximum axis speeds, degrees per second
    max_acceleration: float  # rad/s^2, per joint
    reach: float  # m: shoulder (axis 2) to the flange, arm stretched
    link_hz: float  # the fastest rate the robot's command link takes (FRI: one command per ms)

    @property
    def q_max(self) -> tuple[float, ...]:
        return tuple(math.radians(v) for v in self.q_max_deg)

    @property
    def qd_max(self) -> tuple[float, ...]:
        return tuple(math.radians(v) for v in self.qd_max_deg_s)


DATASHEETS: dict[str, RobotDatasheet] = {
    "iiwa7": RobotDatasheet(
        kind="KUKA LBR iiwa 7 R800",
        q_max_deg=(170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0),
        qd_max_deg_s=(98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0),
        max_acceleration=20.0,
        reach=0.926,  # 0.4 + 0.4 + 0.126 (flange)
        link_hz=1000.0,
    ),
}
