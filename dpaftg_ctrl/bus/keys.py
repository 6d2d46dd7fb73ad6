"""The key scheme of the bus: ``<prefix>/<cell>/<topic>[/<device>]``.

| key                               | message        | rate            | publisher     |
|-----------------------------------|----------------|-----------------|---------------|
| ``<p>/<cell>/joints/<robot>``     | JointStateMsg  | control rate    | control node  |
| ``<p>/<cell>/wrench/<sensor>``    | WrenchMsg      | control rate    | control node  |
| ``<p>/<cell>/gripper/<gripper>``  | GripperMsg     | control rate    | control node  |
| ``<p>/<cell>/command/<robot>``    | VectorMsg      | control rate    | control node  |
| ``<p>/<cell>/status``             | StatusMsg      | control rate    | control node  |
| ``<p>/<cell>/task``               | TaskMsg        | planner rate    | control node  |
| ``<p>/<cell>/plan``               | PlanMsg        | planner rate    | planner node  |
| ``<p>/<cell>/event``              | EventMsg       | when they occur | either node   |
| ``<p>/<cell>/estop``              | EStopMsg       | when pressed    | anyone        |
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["Keys"]

_PART = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class Keys:
    prefix: str
    cell: str

    def __post_init__(self) -> None:
        for part in (*self.prefix.split("/"), self.cell):
            if not _PART.match(part):
                raise ValueError(f"bad key part '{part}' (letters, digits, '_' and '-' only)")

    def _k(self, *parts: str) -> str:
        for part in parts:
            if not _PART.match(part):
                raise ValueError(f"bad key part '{part}'")
        return "/".join((self.prefix, self.cell, *parts))

    def joints(self, robot: str) -> str:
        return self._k("joints", robot)

    def wrench(self, sensor: str) -> str:
        return self._k("wrench", sensor)

    def gripper(self, name: str) -> str:
        return self._k("gripper", name)

    def command(self, robot: str) -> str:
        return self._k("command", robot)

    @property
    def status(self) -> str:
        return self._k("status")

    @property
    def task(self) -> str:
        return self._k("task")

    @property
    def plan(self) -> str:
        return self._k("plan")

    @property
    def event(self) -> str:
        return self._k("event")

    @property
    def estop(self) -> str:
        return self._k("estop")

    @property
    def all(self) -> str:
        return f"{self.prefix}/{self.cell}/**"

    def topic(self, key: str) -> tuple[str, str]:
        """(topic, device) of a key of this cell, e.g. ("joints", "chisel_arm"); device "" for cell-wide keys."""
        head = f"{self.prefix}/{self.cell}/"
        if not key.startswith(head):
            raise ValueError(f"key '{key}' is not under '{head}'")
        topic, _, device = key[len(head):].partition("/")
        return topic, device
