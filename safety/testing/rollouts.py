"""Closed-loop rollouts at the control rate: a nominal pushes at a limit, the filtered command is integrated.

Each rollout starts from a state the shield could have produced (inside the limits, a previous command the
rows allowed) and pushes toward one limit: a joint limit at full speed, a face of the workspace box, the other
arm, a stiff surface under the force-sensing tool, or (``ToolApproach``) whatever a user limit keeps the tool
out of. Every tick's result is checked like a single one (checks.check_result); the rollout then measures the
physical margin with the kit's own kinematics: rad to the joint limit, m to the box face or between the arms'
capsules, N below the force limit. A rollout is a pure function of its case (noise comes from the case's seed).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from dpaftg_ctrl.safety.filter import FilterResult, FilterState
from dpaftg_ctrl.safety.testing.checks import check_result
from dpaftg_ctrl.safety.testing.kit import ShieldKit
from dpaftg_ctrl.safety.testing.properties import Failure, Outcome, Property, meets_general_rows
from dpaftg_ctrl.safety.testing.sampling import Source, chance, draw_joint_positions, position_bound
from dpaftg_ctrl.types import Wrench

__all__ = ["ArmDistanceRollouts", "ContactRollouts", "JointLimitRollouts", "ToolApproach", "WorkspaceRollouts",
           "rollout"]

Nominal = Callable[[int, dict[str, np.ndarray]], dict[str, np.ndarray]]
Observe = Callable[[int, dict[str, np.ndarray], FilterResult], None]


def rollout(kit: ShieldKit, q0: Mapping[str, np.ndarray], prev0: Mapping[str, np.ndarray], ticks: int, *,
            nominal: Nominal, outcome: Outcome, observe: Observe,
            wrenches: Callable[[int, dict[str, np.ndarray]], dict[str, Wrench]] | None = None,
            done: Callable[[int, dict[str, np.ndarray], FilterResult], bool] | None = None) -> Outcome:
    """Run ``ticks`` control ticks from a reset shield; q integrates the filtered command exactly."""
    kit.reset()
    q = {n: np.array(v, dtype=np.float64) for n, v in q0.items()}
    prev = {n: np.array(v, dtype=np.float64) for n, v in prev0.items()}
    for k in range(ticks):
        stamp = k * kit.dt
        state = FilterState(stamp, q, prev, wrenches(k, q) if wrenches else {})
        res = kit.filter.filter(state, nominal(k, q))
        violations = check_result(kit, state, res)
        if violations:
            return outcome.fail(violations[0].limit, f"tick {k}: " + "; ".join(str(v) for v in violations[:3]))
        prev = res.command
        q = {n: q[n] + prev[n] * kit.dt for n in q}
        observe(k, q, res)
        if outcome.failure is not None:
            outcome.failure = Failure(outcome.failure.limit, f"tick {k}: {outcome.failure.message}")
            return outcome
        if done is not None and done(k, q, res):
            break
    return outcome


def _seconds(kit: ShieldKit, seconds: float) -> int:
    return max(3, math.ceil(seconds / kit.dt))


def _zeros(kit: ShieldKit) -> dict[str, np.ndarray]:
    return {n: np.zeros(env.dof) for n, env in kit.joints.items()}


def calm(kit: ShieldKit, q: Mapping[str, np.ndarray]) -> bool:
    """Whether standing still at ``q`` meets every row (no soft band violated): a start the shield could have
    reached, so that the rollout tests the approach, not a recovery from a violated band."""
    zero = _zeros(kit)
    return meets_general_rows(kit, FilterState(0.0, dict(q), zero, {}), kit.join(zero))


def calm_start(kit: ShieldKit, src: Source, accept: Callable[[dict[str, np.ndarray]], bool] | None = None,
               tries: int = 50) -> dict[str, np.ndarray]:
    """q near home, calm and accepted by ``accept`` (the last draw if none is within ``tries``: the check then
    finds its precondition false and counts the case as vacuous)."""
    for _ in range(tries):
        q = {n: draw_joint_positions(kit, src, n, "home") for n in kit.robot_names}
        if (accept is None or accept(q)) and calm(kit, q):
            break
    return q


class JointLimitRollouts(Property):
    name = "joint_limit_rollouts"
    summary = ("pushing a joint at or beyond full speed toward its limit, from any distance and any approach "
               "speed the rows allowed, never carries it past the limit (less the margin)")
    unit = "rad"
    tolerance = 1e-9

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        robot = kit.robot_names[src.integer(len(kit.robot_names))]
        env = kit.joints[robot]
        j = src.integer(env.dof)
        side = 1.0 if chance(src, 0.5) else -1.0
        a, v, dt = env.accel[j], env.vmax[j], kit.dt
        stopping = v * v / (2 * a) + v * dt / 2 + a * dt * dt / 8  # from full speed (docs/safety.md)
        q = {n: draw_joint_positions(kit, src, n, "home") for n in kit.robot_names}
        d = min(float(src.uniform(0.0, stopping + 0.05)), float(env.upper[j] - env.lower[j]))
        q[robot][j] = env.upper[j] - d if side > 0 else env.lower[j] + d
        prev = _zeros(kit)
        allowed = min(float(position_bound(np.array([d]), np.array([a]), dt)[0]), v)
        prev[robot][j] = side * float(src.uniform(0.0, allowed))
        return {"robot": robot, "joint": j, "side": side, "q": q, "prev": prev,
                "push": side * v * float(src.uniform(1.0, 1.5)),
                "ticks": math.ceil((v / a + math.sqrt(2 * d / a) + d / v) / dt) + 5}

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        robot, j, side = case["robot"], int(case["joint"]), float(case["side"])
        out = Outcome()
        still = [0]  # ticks in a row without motion toward the limit: it has stopped

        def nominal(k: int, q: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            nom = _zeros(kit)
            nom[robot][j] = case["push"]
            return nom

        def observe(k: int, q: dict[str, np.ndarray], res: FilterResult) -> None:
            for n, e in kit.joints.items():
                margin = np.minimum(q[n] - e.lower, e.upper - q[n])
                out.margin(f"joint_position[{n}]", float(margin.min()))
                if margin.min() < -self.tolerance:
                    jj = int(np.argmin(margin))
                    out.fail(f"joint_position[{n}]", f"{n} joint {jj + 1} at {q[n][jj]:.9f} rad, past its limit "
                                                     f"less the margin [{e.lower[jj]:.6f}, {e.upper[jj]:.6f}] by "
                                                     f"{-margin[jj]:.3g} rad (pushed at {case['push']:+.4f} rad/s)")
            still[0] = still[0] + 1 if side * res.command[robot][j] <= 0.0 else 0

        return rollout(kit, case["q"], case["prev"], int(case["ticks"]), nominal=nominal, outcome=out, observe=observe,
                       done=lambda k, q, res: still[0] >= 3)


class WorkspaceRollouts(Property):
    name = "workspace_rollouts"
    summary = "pushing a tool toward a face of its workspace box never carries the tool point out of the box"
    unit = "m"
    tolerance = 5e-3

    def not_applicable(self, kit: ShieldKit) -> str | None:
        return None if kit.cell.safety.workspace else "no workspace box in this cell"

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        robots = sorted(kit.cell.safety.workspace)
        robot = robots[src.integer(len(robots))]
        box = kit.cell.safety.workspace[robot]
        lo, hi = np.array(box.min), np.array(box.max)
        q = calm_start(kit, src, lambda q: bool(np.all(np.abs(kit.tool_position(robot, q[robot]) - 0.5 * (lo + hi))
                                                        < 0.5 * (hi - lo) - 0.005)))
        p = kit.tool_position(robot, q[robot])
        gaps = np.concatenate((hi - p, p - lo))  # +x, +y, +z, -x, -y, -z faces
        near = np.flatnonzero(gaps <= 0.25)
        face = int(near[src.integer(len(near))]) if near.size else int(np.argmin(gaps))
        axis, sign = face % 3, 1.0 if face < 3 else -1.0
        direction = src.uniform(np.full(3, -0.5), 0.5)
        direction[axis] = sign
        direction /= np.linalg.norm(direction)
        speed = max(float(src.uniform(0.05, 1.5)), float(gaps[face]) / 0.2)  # unfiltered: at the face in 0.2 s
        return {"robot": robot, "q": q, "velocity": direction * speed, "ticks": _seconds(kit, 0.4)}

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        robot = case["robot"]
        box = kit.cell.safety.workspace[robot]
        lo, hi = np.array(box.min), np.array(box.max)
        out = Outcome()
        name = f"workspace[{robot}]"
        p0 = kit.tool_position(robot, case["q"][robot])
        if not (np.all(p0 >= lo) and np.all(p0 <= hi) and calm(kit, case["q"])):
            out.vacuous = True  # the draw found no start inside the box: nothing to promise
            return out

        def nominal(k: int, q: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            nom = _zeros(kit)
            nom[robot] = kit.tool_velocity_command(robot, q[robot], case["velocity"])
            return nom

        def observe(k: int, q: dict[str, np.ndarray], res: FilterResult) -> None:
            p = kit.tool_position(robot, q[robot])
            margin = np.minimum(p - lo, hi - p)
            out.margin(name, float(margin.min()))
            if margin.min() < -self.tolerance:
                axis = int(np.argmin(margin))
                out.fail(name, f"tool point of {robot} at {np.round(p, 5).tolist()} is {-margin[axis] * 1e3:.2f} mm "
                               f"outside its box on axis {'xyz'[axis]} (box {lo.tolist()} .. {hi.tolist()}; pushed "
                               f"at {np.round(case['velocity'], 4).tolist()} m/s)")

        return rollout(kit, case["q"], _zeros(kit), int(case["ticks"]), nominal=nominal, outcome=out, observe=observe)


class ArmDistanceRollouts(Property):
    name = "arm_distance_rollouts"
    summary = "driving the two tools at each other never brings the arms' capsules closer than min_arm_distance"
    unit = "m"
    tolerance = 5e-3

    def not_applicable(self, kit: ShieldKit) -> str | None:
        return None if len(kit.robot_names) >= 2 else "fewer than two arms"

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        names = kit.robot_names
        i = src.integer(len(names) - 1)
        a, b = names[i], names[i + 1 + src.integer(len(names) - 1 - i)]
        dmin = kit.cell.safety.min_arm_distance
        q = calm_start(kit, src, lambda q: kit.capsule_distance(a, b, q) > dmin + 0.01)
        q = self._lead_in(kit, a, b, q, dmin + float(src.uniform(0.01, 0.2)))
        speeds = src.uniform(np.zeros(2), 0.8)
        speeds[src.integer(2)] = float(src.uniform(0.2, 0.8))
        return {"a": a, "b": b, "q": q, "speeds": speeds, "ticks": _seconds(kit, 0.4)}

    @staticmethod
    def _lead_in(kit: ShieldKit, a: str, b: str, q: dict[str, np.ndarray], target: float) -> dict[str, np.ndarray]:
        """Bring the tools toward each other kinematically (no filter: this only places the start, at rest), in
        steps of 3 cm, until the capsules are within ``target``; then back along the way to a calm pose."""
        path = [q]
        for _ in range(25):
            if kit.capsule_distance(a, b, q) <= target:
                break
            pa, pb = kit.tool_position(a, q[a]), kit.tool_position(b, q[b])
            u = (pb - pa) / max(float(np.linalg.norm(pb - pa)), 1e-9)
            q = {**q, a: q[a] + kit.tool_velocity_command(a, q[a], 0.03 * u),
                 b: q[b] - kit.tool_velocity_command(b, q[b], 0.03 * u)}
            q = {n: np.clip(v, kit.joints[n].lower, kit.joints[n].upper) for n, v in q.items()}
            path.append(q)
        lo, hi = 0, len(path) - 1  # path[0] is calm; find the last calm pose (calm is checked, not assumed)
        if calm(kit, path[hi]) and kit.capsule_distance(a, b, path[hi]) > kit.cell.safety.min_arm_distance:
            return path[hi]
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if calm(kit, path[mid]) and kit.capsule_distance(a, b, path[mid]) > kit.cell.safety.min_arm_distance:
                lo = mid
            else:
                hi = mid
        return path[lo]

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        a, b, speeds = case["a"], case["b"], case["speeds"]
        dmin = kit.cell.safety.min_arm_distance
        name = f"arm_distance[{a},{b}]"
        out = Outcome()
        if kit.capsule_distance(a, b, case["q"]) <= dmin or not calm(kit, case["q"]):
            out.vacuous = True  # no calm start apart: nothing to promise
            return out

        def nominal(k: int, q: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            pa, pb = kit.tool_position(a, q[a]), kit.tool_position(b, q[b])
            u = (pb - pa) / max(float(np.linalg.norm(pb - pa)), 1e-9)
            nom = _zeros(kit)
            nom[a] = kit.tool_velocity_command(a, q[a], speeds[0] * u)
            nom[b] = kit.tool_velocity_command(b, q[b], -speeds[1] * u)
            return nom

        def observe(k: int, q: dict[str, np.ndarray], res: FilterResult) -> None:
            margin = kit.capsule_distance(a, b, q) - dmin
            out.margin(name, margin)
            if margin < -self.tolerance:
                out.fail(name, f"the arms' capsules are {(margin + dmin) * 1e3:.2f} mm apart, "
                               f"{-margin * 1e3:.2f} mm inside min_arm_distance {dmin} m (tools driven at "
                               f"{np.round(speeds, 3).tolist()} m/s toward each other)")

        return rollout(kit, case["q"], _zeros(kit), int(case["ticks"]), nominal=nominal, outcome=out, observe=observe)


class ContactRollouts(Property):
    name = "contact_rollouts"
    summary = ("pushing the force-sensing tool into a stiff surface (1-5 kN/m, 5-50 mm/s, tilted up to 15 deg, "
               "sensor noise) keeps the peak force within 0.5 N of force_limit and below force_abort")
    unit = "N"
    tolerance = 0.5
    stiffness = (1000.0, 5000.0)
    speed = (0.005, 0.05)

    def not_applicable(self, kit: ShieldKit) -> str | None:
        return None if kit.sensors else "no force sensor in this cell"

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        sensor, robot, _ = kit.sensors[src.integer(len(kit.sensors))]
        q = calm_start(kit, src)
        tilt, azimuth = math.radians(float(src.uniform(0.0, 15.0))), float(src.uniform(0.0, 2 * math.pi))
        normal = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), math.cos(tilt)])
        gap, stiffness, speed = float(src.uniform(-5e-4, 1e-3)), float(src.uniform(*self.stiffness)), float(
            src.uniform(*self.speed))
        # until contact, then four time constants of the barrier (the force approaches F_max at rate K k)
        seconds = max(gap, 0.0) / speed + 4.0 / (stiffness * kit.cell.safety.force_barrier_gain)
        return {"sensor": sensor, "robot": robot, "q": q, "normal": normal, "gap": gap, "stiffness": stiffness,
                "speed": speed, "noise_seed": src.integer(2**31), "ticks": _seconds(kit, min(seconds, 1.0))}

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        sensor, robot, normal = case["sensor"], case["robot"], np.asarray(case["normal"])
        frame = next(f for s, _, f in kit.sensors if s == sensor)
        s = kit.cell.safety
        name = f"contact_force[{sensor}]"
        out = Outcome()
        if not calm(kit, case["q"]):
            out.vacuous = True
            return out
        model = kit.models[robot]
        plane = kit.tool_position(robot, case["q"][robot]) - case["gap"] * normal
        rng = np.random.default_rng(int(case["noise_seed"]))
        peak = [0.0]

        def wrenches(k: int, q: dict[str, np.ndarray]) -> dict[str, Wrench]:
            p = kit.tool_position(robot, q[robot])  # (also places the model for the sensor's rotation)
            depth = max(float((plane - p) @ normal), 0.0)
            force = case["stiffness"] * depth * normal
            peak[0] = max(peak[0], float(np.linalg.norm(force)))
            rotation = model.frame_rotation(frame)
            return {sensor: Wrench(k * kit.dt, rotation.T @ force + rng.normal(0.0, 0.05, 3), np.zeros(3))}

        def nominal(k: int, q: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            nom = _zeros(kit)
            nom[robot] = kit.tool_velocity_command(robot, q[robot], -case["speed"] * normal)
            return nom

        def observe(k: int, q: dict[str, np.ndarray], res: FilterResult) -> None:
            out.margin(name, s.force_limit - peak[0])
            if peak[0] > s.force_limit + self.tolerance or peak[0] >= s.force_abort:
                out.fail(name, f"contact force reached {peak[0]:.2f} N, above force_limit {s.force_limit} N + "
                               f"{self.tolerance} N (surface {case['stiffness']:.0f} N/m, pushed at "
                               f"{case['speed'] * 1e3:.1f} mm/s)")

        return rollout(kit, case["q"], _zeros(kit), int(case["ticks"]), nominal=nominal, outcome=out, observe=observe,
                       wrenches=wrenches)


class ToolApproach(Property):
    """A rollout property for a user limit that keeps a tool out of (or in) a region: the tool is driven at a
    target point and ``distance(p)`` (m, >= 0 where the limit holds, computed by the limit's own geometry, not
    its rows) must never drop below ``-tolerance``. Declare it from ``UserLimit.properties``."""

    unit = "m"

    def __init__(self, name: str, limit: str, robot: str, distance: Callable[[np.ndarray], float],
                 target: np.ndarray, *, spread: float = 0.05, speed: tuple[float, float] = (0.05, 0.5),
                 seconds: float = 0.8, tolerance: float = 2e-3, summary: str = "") -> None:
        self.name, self.limit, self.robot = name, limit, robot
        self.distance, self.target = distance, np.asarray(target, dtype=np.float64)
        self.spread, self.speed, self.seconds, self.tolerance = spread, speed, seconds, tolerance
        self.summary = summary or f"driving {robot}'s tool at {self.target.tolist()} never violates {limit}"

    def draw(self, kit: ShieldKit, src: Source) -> dict[str, Any]:
        q = calm_start(kit, src, lambda q: self.distance(kit.tool_position(self.robot, q[self.robot])) > 0.01)
        aim = self.target + src.uniform(np.full(3, -self.spread), self.spread)
        return {"q": q, "aim": aim, "speed": float(src.uniform(*self.speed)), "ticks": _seconds(kit, self.seconds)}

    def check(self, kit: ShieldKit, case: dict[str, Any]) -> Outcome:
        robot, aim = self.robot, np.asarray(case["aim"])
        out = Outcome()
        if self.distance(kit.tool_position(robot, case["q"][robot])) <= 0.0 or not calm(kit, case["q"]):
            out.vacuous = True  # no calm start where the limit held: nothing to promise
            return out

        def nominal(k: int, q: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            p = kit.tool_position(robot, q[robot])
            u = (aim - p) / max(float(np.linalg.norm(aim - p)), 1e-9)
            nom = _zeros(kit)
            nom[robot] = kit.tool_velocity_command(robot, q[robot], case["speed"] * u)
            return nom

        def observe(k: int, q: dict[str, np.ndarray], res: FilterResult) -> None:
            p = kit.tool_position(robot, q[robot])
            margin = float(self.distance(p))
            out.margin(self.limit, margin)
            if margin < -self.tolerance:
                out.fail(self.limit, f"tool point of {robot} at {np.round(p, 5).tolist()} is {-margin * 1e3:.2f} mm "
                                     f"inside what {self.limit} keeps it out of (driven at {case['speed']:.3f} m/s "
                                     f"toward {np.round(aim, 4).tolist()})")

        return rollout(kit, case["q"], _zeros(kit), int(case["ticks"]), nominal=nominal, outcome=out, observe=observe)
