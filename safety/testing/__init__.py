"""A testing kit for the shield: prove a cell file, and limits of one's own, with one command and with pytest.

    dpaftg verify-shield --cell CELL [--cases N] [--seed S] [--report DIR]

The same pieces serve a user's own tests (the pytest plugin ``dpaftg_shield`` provides fixtures; hypothesis
strategies are in ``dpaftg_ctrl.safety.testing.strategies``): ``ShieldKit`` (a cell's filter, monitor and
independent references), ``assert_result_safe`` (one result against the independently recomputed rows,
each violation in words), the properties and rollouts ``verify-shield`` runs. docs/safety-testing.md.
"""

from dpaftg_ctrl.safety.testing.checks import (
    ShieldCheckError,
    Violation,
    assert_brakes,
    assert_result_safe,
    check_result,
    hard_row_violations,
)
from dpaftg_ctrl.safety.testing.kit import JointEnvelope, ShieldKit
from dpaftg_ctrl.safety.testing.properties import Outcome, Property
from dpaftg_ctrl.safety.testing.rollouts import ToolApproach, rollout
from dpaftg_ctrl.safety.testing.runner import assert_holds, replay, shield_properties, verify

__all__ = ["JointEnvelope", "Outcome", "Property", "ShieldCheckError", "ShieldKit", "ToolApproach", "Violation",
           "assert_brakes", "assert_holds", "assert_result_safe", "check_result", "hard_row_violations", "replay",
           "rollout", "shield_properties", "verify"]
