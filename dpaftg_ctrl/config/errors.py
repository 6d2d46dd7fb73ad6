"""Configuration faults, each with the file, line and key path where it is."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from dpaftg_ctrl.errors import InputError

__all__ = ["ConfigError", "ConfigFault", "format_path"]


def format_path(path: Sequence[str | int]) -> str:
    """('robots', 0, 'base_pose', 'xyz', 1) -> 'robots[0].base_pose.xyz[1]'; () -> '<root>'."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "<root>"


@dataclass(frozen=True)
class ConfigFault:
    """``override``: the ``--set KEY=VALUE`` item that gave the faulty value (then it, not the file's line, is
    where the fault is)."""

    file: str
    line: int | None
    path: tuple[str | int, ...]
    reason: str
    override: str | None = None

    def __str__(self) -> str:
        if self.override is not None:
            return f"--set {self.override}: {format_path(self.path)}: {self.reason}"
        line = self.line if self.line is not None else 0
        return f"{self.file}:{line}: {format_path(self.path)}: {self.reason}"


class ConfigError(InputError):
    """A configuration file was refused. ``faults`` lists every problem found, in file order."""

    def __init__(self, faults: Sequence[ConfigFault]) -> None:
        # one fault once (a shared setting checked against each robot reports once), in file order
        self.faults = sorted(dict.fromkeys(faults), key=lambda f: (f.override is not None, f.file, f.line or 0))
        super().__init__("\n".join(str(f) for f in self.faults))
