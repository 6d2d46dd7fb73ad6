"""Independent checks of one filter result, each violation told in words.

The hard rows are recomputed here from the config and the model (``ShieldKit.joints``, the formulas of
docs/safety.md), never read from the filter, so a wrong row in the filter is found rather than confirmed.
General rows of limits that are hard (``soft = False``, e.g. a user's own) are evaluated on the kit's second
filter instance. A braked result is judged by what the fallback promises instead: per joint it decelerates
(same sign as the previous command, no faster, by at most a dt) or it returns from a violated limit, inward,
at most a dt / 2.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from dpaftg_ctrl.safety.filter import FilterResult, FilterState
from dpaftg_ctrl.safety.testing.kit import JointEnvelope, ShieldKit
from dpaftg_ctrl.safety.testing.sampling import position_interval

__all__ = ["HARD_TOLERANCE", "ShieldCheckError", "Violation", "assert_brakes", "assert_result_safe",
           "brake_margins", "brake_violations", "check_result", "effective_previous", "hard_row_violations"]

HARD_TOLERANCE = 1e-6  # rad/s: what docs/safety.md promises for every hard row (to rounding in practice)
BRAKE_EPS = 1e-9


@dataclass(frozen=True)
class Violation:
    """One violated row: the limit's name (as the filter names it), the row, the excess, and the row in words."""

    limit: str
    row: int
    excess: float
    words: str

    def __str__(self) -> str:
        return self.words


class ShieldCheckError(AssertionError):
    """A filter result broke a promise of the shield; the message lists the violated rows in words."""

    def __init__(self, violations: list[Violation], context: str = "") -> None:
        self.violations = violations
        lines = [str(v) for v in violations[:8]]
        if len(violations) > 8:
            lines.append(f"... and {len(violations) - 8} more")
        super().__init__((context + ":\n  " if context else "") + "\n  ".join(lines))


def _joint(kit: ShieldKit, robot: str, j: int) -> str:
    names = kit.models[robot].joint_names
    return f"{robot} joint {j + 1} ({names[j]})" if j < len(names) else f"{robot} joint {j + 1}"


def effective_previous(kit: ShieldKit, state: FilterState, robot: str,
                       fallback: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
    """The previous command the brake starts from: the state's, or (missing or bad) the filter's own last one
    (``fallback``; zero after a reset)."""
    dof = kit.joints[robot].dof
    value = state.qd_prev.get(robot) if isinstance(state.qd_prev, Mapping) else None
    try:
        v = np.asarray(value, dtype=np.float64)
        if value is not None and v.shape == (dof,) and np.isfinite(v).all():
            return v
    except (TypeError, ValueError):
        pass
    return np.asarray(fallback[robot], dtype=np.float64) if fallback else np.zeros(dof)


def hard_row_violations(kit: ShieldKit, state: FilterState, command: Mapping[str, np.ndarray],
                        tol: float = HARD_TOLERANCE) -> tuple[list[Violation], dict[str, float]]:
    """Position (with braking distance), velocity and acceleration rows of every arm, plus the hard general
    rows of any limit; returns the violations and the smallest margin (bound - value) per limit."""
    out: list[Violation] = []
    margins: dict[str, float] = {}
    relax_share = kit.cell.safety.acceleration_relax
    dt = kit.dt
    names = kit.robot_names
    v = np.concatenate([np.asarray(command[n], dtype=np.float64) for n in names])
    q = np.concatenate([np.asarray(state.q[n], dtype=np.float64) for n in names])
    prev = np.concatenate([np.asarray(state.qd_prev[n], dtype=np.float64) for n in names])
    pos, vel, acc = _margins(kit.flat, q, v, prev, dt=dt, relax_share=relax_share, tol=tol)  # all arms in one pass
    for kind, m in (("position", pos), ("velocity", vel), ("acceleration", acc)):
        for name, low in zip(names, np.minimum.reduceat(m, kit.offsets), strict=True):
            margins[f"joint_{kind}[{name}]"] = float(low)
    if min(pos.min(), vel.min(), acc.min()) < -tol:
        out = _joint_words(kit, state, command, tol)
    if not kit.has_hard_general:
        return out, margins
    x = kit.join(command)
    for lim, rows in kit.general_rows(state):
        if lim.soft:
            continue
        gx = rows.A @ x[rows.columns]
        margin = np.minimum(rows.hi - gx, gx - rows.lo)
        margins[lim.name] = float(margin.min()) if margin.size else np.inf
        for k in np.flatnonzero(margin < -tol):
            out.append(Violation(lim.name, int(k), float(-margin[k]),
                                 f"{lim.name} row {k} (hard general row): A x = {gx[k]:+.6g} outside "
                                 f"[{rows.lo[k]:+.6g}, {rows.hi[k]:+.6g}] by {-margin[k]:.3g}"))
    return out, margins


def _margins(env: JointEnvelope, q: np.ndarray, v: np.ndarray, prev: np.ndarray, *, dt: float, relax_share: float,
             tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per joint: margins of the position, velocity and acceleration rows (bound - value)."""
    lo, hi = position_interval(env, q, dt)
    step = env.accel * dt
    # The acceleration row may yield to the position/velocity interval by at most acceleration_relax a dt,
    # and only where the two miss each other (then the command is that interval's nearest point).
    plo, phi = np.maximum(lo, -env.vmax), np.minimum(hi, env.vmax)
    miss = np.maximum(np.maximum(prev - step - phi, plo - (prev + step)), 0.0)
    allowed = step + np.where(miss <= relax_share * step + tol, miss, 0.0)
    return np.minimum(hi - v, v - lo), env.vmax - np.abs(v), allowed - np.abs(v - prev)


def _joint_words(kit: ShieldKit, state: FilterState, command: Mapping[str, np.ndarray],
                 tol: float) -> list[Violation]:
    """The violated joint rows, one arm at a time, in words."""
    out: list[Violation] = []
    dt = kit.dt
    for robot, env in kit.joints.items():
        v = np.asarray(command[robot], dtype=np.float64)
        q = np.asarray(state.q[robot], dtype=np.float64)
        prev = np.asarray(state.qd_prev[robot], dtype=np.float64)
        lo, hi = position_interval(env, q, dt)
        step = env.accel * dt
        pos, vel, acc = _margins(env, q, v, prev, dt=dt, relax_share=kit.cell.safety.acceleration_relax, tol=tol)
        allowed = acc + np.abs(v - prev)
        names = (f"joint_position[{robot}]", f"joint_velocity[{robot}]", f"joint_acceleration[{robot}]")
        for j in np.flatnonzero(pos < -tol):
            up = v[j] > hi[j]
            bound, limit = (hi[j], env.upper[j]) if up else (lo[j], env.lower[j])
            out.append(Violation(names[0], int(j), float(-pos[j]),
                                 f"{names[0]} row {j} ({_joint(kit, robot, j)}, {'upper' if up else 'lower'} braking "
                                 f"bound): command {v[j]:+.6f} rad/s {'above' if up else 'below'} the bound "
                                 f"{bound:+.6f} rad/s by {-pos[j]:.3g} (q = {q[j]:.5f} rad, limit less the "
                                 f"margin {limit:.5f} rad, {abs(limit - q[j]):.5f} rad away, a = {env.accel[j]:g} "
                                 f"rad/s^2, dt = {dt:.6g} s)"))
        for j in np.flatnonzero(vel < -tol):
            out.append(Violation(names[1], int(j), float(-vel[j]),
                                 f"{names[1]} row {j} ({_joint(kit, robot, j)}): |command| = {abs(v[j]):.6f} rad/s "
                                 f"above the velocity limit {env.vmax[j]:.6f} rad/s (velocity_fraction x qd_max) "
                                 f"by {-vel[j]:.3g}"))
        for j in np.flatnonzero(acc < -tol):
            out.append(Violation(names[2], int(j), float(-acc[j]),
                                 f"{names[2]} row {j} ({_joint(kit, robot, j)}): |command - previous| = "
                                 f"|{v[j]:+.6f} - {prev[j]:+.6f}| = {abs(v[j] - prev[j]):.6f} rad/s above "
                                 f"a dt = {step[j]:.6f} rad/s (allowed {allowed[j]:.6f} with the relaxation) by "
                                 f"{-acc[j]:.3g}"))
    return out


def brake_margins(env: JointEnvelope, dt: float, q: np.ndarray | None, prev: np.ndarray,
                  cmd: np.ndarray) -> np.ndarray:
    """Per joint, the margin of the fallback's promise: a step of at most a dt from the previous command (it
    never brakes harder than the acceleration limit either, unless that command was beyond the velocity
    limit), and then either decelerating (same sign, no faster:
    |prev| - |cmd|) or, beyond a limit (less the margin), returning inward at most a dt / 2 (a dt / 2 - |cmd|).
    Needs no kit: the brake alone can be judged for any numbers."""
    decel = np.where(cmd * prev >= -BRAKE_EPS, np.abs(prev) - np.abs(cmd), -np.abs(cmd - prev))
    # (a previous command beyond the velocity limit, one the shield could not have sent, is cut to the limit)
    step = np.maximum(env.accel * dt, np.abs(prev) - env.vmax) - np.abs(cmd - prev)
    if q is None or not np.isfinite(q).all():
        return np.minimum(decel, step)
    half = env.accel * dt / 2.0
    ret = np.where(q > env.upper, np.where(cmd <= 0, half - np.abs(cmd), -np.abs(cmd)),
                   np.where(q < env.lower, np.where(cmd >= 0, half - np.abs(cmd), -np.abs(cmd)), -np.inf))
    return np.minimum(np.maximum(decel, ret), step)


def brake_violations(kit: ShieldKit, state: FilterState, command: Mapping[str, np.ndarray],
                     fallback: Mapping[str, np.ndarray] | None = None) -> tuple[list[Violation], float]:
    """The fallback's promise for ``command`` at ``state``; returns violations and the smallest margin."""
    out: list[Violation] = []
    worst = np.inf
    for robot, env in kit.joints.items():
        cmd = command.get(robot)
        v = np.asarray(cmd, dtype=np.float64) if cmd is not None else np.full(env.dof, np.nan)
        if v.shape != (env.dof,) or not np.isfinite(v).all():
            out.append(Violation("braking", 0, np.inf, f"fallback for {robot}: command {cmd!r} is missing or "
                                                       "not finite"))
            continue
        prev = effective_previous(kit, state, robot, fallback)
        raw_q = state.q.get(robot) if isinstance(state.q, Mapping) else None
        q = None
        if raw_q is not None:
            q = np.asarray(raw_q, dtype=np.float64)
            if q.shape != (env.dof,) or not np.isfinite(q).all():
                q = None
        margin = brake_margins(env, kit.dt, q, prev, v)
        speed = env.vmax - np.abs(v)
        worst = min(worst, float(margin.min()), float(speed.min()))
        for j in np.flatnonzero(margin < -BRAKE_EPS):
            where = "inside the limits" if q is None or env.lower[j] <= q[j] <= env.upper[j] else \
                f"beyond a limit (q = {q[j]:.5f} rad, limits less the margin [{env.lower[j]:.5f}, {env.upper[j]:.5f}])"
            out.append(Violation(f"braking[{robot}]", int(j), float(-margin[j]),
                                 f"fallback for {_joint(kit, robot, j)}: previous command {prev[j]:+.6f} rad/s, "
                                 f"braking command {v[j]:+.6f} rad/s: it neither decelerates within a dt = "
                                 f"{env.accel[j] * kit.dt:.6f} rad/s nor returns inward at most a dt / 2 ({where})"))
        for j in np.flatnonzero(speed < -BRAKE_EPS):
            out.append(Violation(f"braking[{robot}]", int(j), float(-speed[j]),
                                 f"fallback for {_joint(kit, robot, j)}: |command| {abs(v[j]):.6f} rad/s above the "
                                 f"velocity limit {env.vmax[j]:.6f} rad/s"))
    return out, worst


def check_result(kit: ShieldKit, state: FilterState, result: FilterResult,
                 fallback: Mapping[str, np.ndarray] | None = None,
                 tol: float = HARD_TOLERANCE) -> list[Violation]:
    """Every promise ``result`` must keep at ``state``: a finite command for every arm; unbraked, every hard
    row (independently recomputed) to ``tol`` and no event; braked, an event and the fallback's promise."""
    for robot, env in kit.joints.items():
        cmd = result.command.get(robot)
        if cmd is None or np.asarray(cmd).shape != (env.dof,) or not np.isfinite(cmd).all():
            return [Violation("command", 0, np.inf, f"command for {robot} is missing or not finite: {cmd!r}")]
    if result.braking:
        out, _ = brake_violations(kit, state, result.command, fallback)
        if result.event is None:
            out.append(Violation("braking", 0, 0.0, "braked without an event"))
        return out
    out, _ = hard_row_violations(kit, state, result.command, tol)
    if result.event is not None:
        out.append(Violation("event", 0, 0.0, f"an event without braking: {result.event}"))
    return out


def assert_result_safe(kit: ShieldKit, state: FilterState, result: FilterResult,
                       fallback: Mapping[str, np.ndarray] | None = None, tol: float = HARD_TOLERANCE) -> None:
    """``check_result``, raising :class:`ShieldCheckError` (an AssertionError) that prints each violated row."""
    violations = check_result(kit, state, result, fallback, tol)
    if violations:
        raise ShieldCheckError(violations, f"filter result at stamp {state.stamp} breaks the shield's promises")


def assert_brakes(kit: ShieldKit, state: FilterState, command: Mapping[str, np.ndarray],
                  fallback: Mapping[str, np.ndarray] | None = None) -> None:
    """The fallback's promise for a braking ``command`` (e.g. ``kit.filter.brake(state)``), in words."""
    violations, _ = brake_violations(kit, state, command, fallback)
    if violations:
        raise ShieldCheckError(violations, "the braking command does not brake")
