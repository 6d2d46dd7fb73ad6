"""The one error for bad input, shared by the library and the command line.

Library code raises :class:`InputError` (or a subclass: ``config.errors.ConfigError``, a refused policy or
session) when what it was given cannot be used -- a cell file, a checkpoint, a policy name, an option -- and
never ends the process; the CLI maps it to exit code 2 (README, "Exit codes").
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Input that cannot be used, refused before anything was built or moved; the message says what and why."""
