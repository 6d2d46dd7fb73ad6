"""The limit classes of the safety filter: each contributes constraint rows for one tick."""

from dpaftg_ctrl.safety.limits.base import Limit, barrier_rate
from dpaftg_ctrl.safety.limits.distance import ArmDistance, Capsule, iiwa_capsules, pair_distances, segment_distances
from dpaftg_ctrl.safety.limits.force import ContactForceBarrier, LowPassForce
from dpaftg_ctrl.safety.limits.joint import (
    JointAccelerationLimit,
    JointPositionLimit,
    JointVelocityLimit,
    braking_velocity,
)
from dpaftg_ctrl.safety.limits.user import UserLimit, build_user_limits
from dpaftg_ctrl.safety.limits.workspace import WorkspaceBox

__all__ = [
    "ArmDistance",
    "Capsule",
    "ContactForceBarrier",
    "JointAccelerationLimit",
    "JointPositionLimit",
    "JointVelocityLimit",
    "Limit",
    "LowPassForce",
    "UserLimit",
    "WorkspaceBox",
    "barrier_rate",
    "braking_velocity",
    "build_user_limits",
    "iiwa_capsules",
    "pair_distances",
    "segment_distances",
]
