"""Gymnasium environments over the simulated cell (the ``gymnasium`` extra). Importing this module registers
them::

    import gymnasium
    import dpaftg_ctrl.envs  # registers dpaftg/SheetSeparation-v0
    env = gymnasium.make("dpaftg/SheetSeparation-v0", shape="square", seed=0)

or, without the import, ``gymnasium.make("dpaftg_ctrl.envs:dpaftg/SheetSeparation-v0", ...)`` (docs/gymnasium.md).
"""

from __future__ import annotations

import gymnasium

__all__ = ["SHEET_SEPARATION", "register_envs"]

SHEET_SEPARATION = "dpaftg/SheetSeparation-v0"


def register_envs() -> None:
    """Register the environments (once; importing this module does it)."""
    if SHEET_SEPARATION not in gymnasium.registry:
        # no max_episode_steps: the environment truncates at its own max_duration (simulated seconds)
        gymnasium.register(SHEET_SEPARATION, entry_point="dpaftg_ctrl.envs.sheet_separation:SheetSeparationEnv",
                           disable_env_checker=False)


register_envs()
