"""Smoothstep moves of a target pose: where the target is ``progress`` of the way along, and its velocity.

The expert glides its tool along these between edges and from home to the first edge: zero speed at both ends
and one steady profile over the whole move, so that a learned policy sees a skill that spans its windows
instead of a burst at a gain's speed cap (docs/learning.md, fourth and fifth rounds).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

__all__ = ["glide_point", "glide_rotation"]


def glide_point(start: np.ndarray, goal: np.ndarray, progress: float,
                duration: float) -> tuple[np.ndarray, np.ndarray]:
    """The point ``progress`` (0..1) of a smoothstep from ``start`` to ``goal`` taking ``duration`` s, and its
    velocity (the feed-forward): zero speed at both ends, 1.5x the mean speed in the middle."""
    u = min(max(progress, 0.0), 1.0)
    span = goal - start
    return start + span * (u * u * (3.0 - 2.0 * u)), span * (6.0 * u * (1.0 - u) / duration)


def glide_rotation(start: np.ndarray, goal: np.ndarray, progress: float,
                   duration: float) -> tuple[np.ndarray, np.ndarray]:
    """The orientation ``progress`` (0..1) of the way from ``start`` to ``goal`` (world <- frame rotations)
    along the same smoothstep as ``glide_point``, about one fixed world axis, and its angular velocity (world)."""
    u = min(max(progress, 0.0), 1.0)
    axis_angle = pin.log3(goal @ start.T)  # world axis x angle
    rot = pin.exp3(axis_angle * (u * u * (3.0 - 2.0 * u))) @ start
    return rot, axis_angle * (6.0 * u * (1.0 - u) / duration)
