"""What the shield's checks are fed: states, previous commands, nominals, wrenches, cell configurations.

Every draw goes through a :class:`Source`, so the same code feeds ``dpaftg verify-shield`` (a seeded numpy
generator: fast and deterministic for a seed) and the hypothesis strategies of the pytest plugin (draws that
hypothesis can shrink). There is one description of "a state inside the cell's envelope", not two.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from dpaftg_ctrl.config import ConfigError, parse_cell_config
from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.safety.filter import FilterState
from dpaftg_ctrl.safety.testing.kit import JointEnvelope, ShieldKit
from dpaftg_ctrl.types import Wrench

__all__ = ["RATES", "NumpySource", "Source", "accepted_cell", "allowed_interval", "draw_joint_positions",
           "draw_nominal", "draw_previous", "draw_safety_settings", "draw_state", "draw_wrenches",
           "position_bound", "position_interval"]

RATES = (10.0, 20.0, 30.0, 60.0, 120.0, 250.0, 500.0, 1000.0)  # control rates drawn for configurations


class Source(Protocol):
    """Where the randomness comes from."""

    def uniform(self, lo: Any, hi: Any) -> np.ndarray:
        """Floats in [lo, hi], elementwise over the broadcast shape (a 0-d array for scalars)."""

    def integer(self, n: int) -> int:
        """An integer in [0, n)."""


class NumpySource:
    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def uniform(self, lo: Any, hi: Any) -> np.ndarray:
        return np.asarray(self.rng.uniform(lo, hi), dtype=np.float64)

    def integer(self, n: int) -> int:
        return int(self.rng.integers(n))


def chance(src: Source, p: float) -> bool:
    """True with probability ``p`` (always for p >= 1: a hypothesis draw may hit the interval's end, 1.0)."""
    u = float(src.uniform(0.0, 1.0))  # drawn even where p decides alone: the draws that follow stay the same
    return u < p or p >= 1.0


def position_bound(d: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
    """The position row toward a limit ``d`` away, written out from docs/safety.md independently of the limit
    class: the discrete braking bound, at least 0 inside the limit; beyond it a return of min(a dt / 2, -d / dt)."""
    inside = np.maximum(np.sqrt(np.maximum(8.0 * accel * d, 0.0)) / 2.0 - accel * dt / 2.0, 0.0)
    beyond = -np.minimum(accel * dt / 2.0, -d / dt)
    return np.where(d >= 0, inside, beyond)


def position_interval(env: JointEnvelope, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The velocities the position rows allow at ``q`` (both sides in one pass)."""
    n = env.dof
    b = position_bound(np.concatenate((env.upper - q, q - env.lower)), env.accel2, dt)
    return -b[n:], b[:n]


def allowed_interval(env: JointEnvelope, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The velocities the position and velocity rows allow at ``q`` (possibly empty: lo > hi)."""
    lo, hi = position_interval(env, q, dt)
    return np.maximum(lo, -env.vmax), np.minimum(hi, env.vmax)


def draw_joint_positions(kit: ShieldKit, src: Source, robot: str, mode: str = "mixed") -> np.ndarray:
    """q of one arm. ``home``: near the cell's initial q; ``uniform``: anywhere in the (margin-shrunk) limits;
    ``edge``: some joints at or within a few mrad of a limit; ``tolerance``: anywhere up to
    ``limit_tolerance`` beyond the limits (the filter still filters there); ``beyond``: up to 10 % of the range
    past them; ``mixed``: one of the first four."""
    env = kit.joints[robot]
    if mode == "mixed":
        mode = ("home", "uniform", "edge", "tolerance")[src.integer(4)]
    if mode == "home":
        return np.clip(kit.home[robot] + src.uniform(np.full(env.dof, -0.3), 0.3), env.lower, env.upper)
    if mode == "uniform":
        return src.uniform(env.lower, env.upper)
    if mode == "edge":
        q = src.uniform(env.lower, env.upper)
        at = src.uniform(np.zeros(env.dof), 1.0) < 0.4
        side = src.uniform(np.zeros(env.dof), 1.0) < 0.5
        edge = np.where(side, env.upper - src.uniform(np.zeros(env.dof), 3e-3),
                        env.lower + src.uniform(np.zeros(env.dof), 3e-3))
        return np.clip(np.where(at, edge, q), env.lower, env.upper)
    if mode == "tolerance":
        tol = kit.cell.safety.limit_tolerance
        return src.uniform(env.lower - tol, env.upper + tol)
    if mode == "beyond":
        span = env.upper - env.lower
        return src.uniform(env.lower - 0.1 * span, env.upper + 0.1 * span)
    raise ValueError(f"unknown mode '{mode}'")


def draw_previous(kit: ShieldKit, src: Source, robot: str, q: np.ndarray, consistent: bool = True) -> np.ndarray:
    """The previous filtered command: one the limits allowed at ``q`` (``consistent``), or anything up to 1.2x
    the velocity limit (a command the shield could not have produced: the brake must still brake)."""
    env = kit.joints[robot]
    if not consistent:
        return src.uniform(-1.2 * env.vmax, 1.2 * env.vmax)
    lo, hi = allowed_interval(env, q, kit.dt)
    hi = np.maximum(hi, lo)  # an empty interval (beyond one limit, next to the other): its lower end
    return np.clip(src.uniform(lo, hi), lo, hi)


def draw_nominal(kit: ShieldKit, src: Source, scale: float = 1.5) -> dict[str, np.ndarray]:
    """What a policy might ask: up to ``scale`` times the velocity limit, per joint."""
    return {n: src.uniform(-scale * kit.joints[n].vmax, scale * kit.joints[n].vmax) for n in kit.robot_names}


def draw_wrenches(kit: ShieldKit, src: Source, stamp: float, max_force: float = 45.0) -> dict[str, Wrench]:
    """One wrench per force sensor: a random direction, 0 to ``max_force`` newtons, in the sensor frame."""
    out = {}
    for sensor, _, _ in kit.sensors:
        direction = src.uniform(np.full(3, -1.0), 1.0)
        norm = float(np.linalg.norm(direction))
        direction = direction / norm if norm > 1e-6 else np.array([0.0, 0.0, 1.0])
        out[sensor] = Wrench(stamp, direction * float(src.uniform(0.0, max_force)), np.zeros(3))
    return out


def draw_state(kit: ShieldKit, src: Source, *, mode: str = "mixed", consistent: float = 0.75,
               force: float = 45.0, stamp: float = 0.0) -> FilterState:
    """A state: q per ``mode`` (draw_joint_positions), a previous command consistent with it with probability
    ``consistent`` (else arbitrary, sometimes zero), a wrench per sensor half the time (up to ``force`` N)."""
    q, prev = {}, {}
    for name in kit.robot_names:
        q[name] = draw_joint_positions(kit, src, name, mode)
        if chance(src, 0.1):
            prev[name] = np.zeros(kit.joints[name].dof)
        else:
            prev[name] = draw_previous(kit, src, name, q[name], consistent=chance(src, consistent))
    wrenches = draw_wrenches(kit, src, stamp, force) if kit.sensors and chance(src, 0.5) else {}
    return FilterState(stamp, q, prev, wrenches)


# -- cell configurations --------------------------------------------------------------------------------
def draw_safety_settings(src: Source, workspace: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A ``safety:`` section drawn across what the loader bounds (backends, rates of change, margins,
    tolerances), the workspace boxes kept or dropped; the loader still has the last word (accepted_cell)."""
    per_joint = chance(src, 0.5)
    accel: Any = src.uniform(np.full(7, 0.1), 20.0).tolist() if per_joint else float(src.uniform(0.1, 20.0))
    return {
        "backend": ("osqp", "daqp", "quadprog")[src.integer(3)],
        "velocity_fraction": float(src.uniform(0.05, 1.0)),
        "acceleration_limit": accel,
        "position_margin": float(src.uniform(0.0, 0.5)),
        "limit_tolerance": float(src.uniform(0.0, 0.05)),
        "acceleration_relax": float(src.uniform(0.0, 1.0)),
        "min_arm_distance": float(src.uniform(0.01, 0.5)),
        "force_limit": 35.0, "force_abort": 60.0,
        "workspace": dict(workspace) if workspace and chance(src, 0.5) else {},
    }


def accepted_cell(base: Mapping[str, Any], hz: float, safety: Mapping[str, Any]) -> CellConfig | None:
    """``base`` (a cell file's data) at control rate ``hz`` with ``safety``; None where the loader refuses it:
    a configuration the loader refuses never runs, so only accepted ones need to be safe."""
    import yaml

    data = {**base, "rates": {"control_hz": hz, "planner_hz": 5.0}, "safety": dict(safety)}
    if base.get("simulation") is not None:
        data["simulation"] = {**base["simulation"], "physics_hz": hz * math.ceil(1000.0 / hz)}
    try:
        return parse_cell_config(yaml.safe_dump(data), "drawn.yaml")
    except ConfigError:
        return None
