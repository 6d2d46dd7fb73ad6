"""An integrator's own limit for dpaftg's safety shield: a keep-out box around the clamp (docs/safety-testing.md)."""

from clamp_keepout.limit import KeepOutBox

__all__ = ["KeepOutBox"]
