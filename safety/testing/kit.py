"""A cell's shield under test, with what the checks compare it against.

``ShieldKit`` holds the filter and monitor built from a cell file exactly as the runtime builds them, and, to
judge their outputs, numbers and kinematics of its own: the joint limits recomputed from the config and the
robot models (never read back from the filter), an independent model per arm, and a second filter instance
whose limits' rows can be evaluated at any state without touching the first one's solver or memory.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dpaftg_ctrl.config.cell import CellConfig, load_cell_config, parse_cell_config
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.safety.context import TickContext
from dpaftg_ctrl.safety.filter import FilterState, SafetyFilter
from dpaftg_ctrl.safety.limits import Limit, UserLimit, iiwa_capsules, pair_distances
from dpaftg_ctrl.safety.monitor import SafetyMonitor
from dpaftg_ctrl.safety.rows import Rows

__all__ = ["JointEnvelope", "ShieldKit"]


@dataclass(frozen=True)
class JointEnvelope:
    """One arm's joint numbers from the config and the model alone (what the shield must respect)."""

    q_min: np.ndarray  # the model's limits
    q_max: np.ndarray
    lower: np.ndarray  # shrunk by position_margin: the limits the position rows keep
    upper: np.ndarray
    vmax: np.ndarray  # velocity_fraction * qd_max
    accel: np.ndarray  # per joint

    @property
    def dof(self) -> int:
        return int(self.lower.shape[0])

    @functools.cached_property
    def accel2(self) -> np.ndarray:
        """``accel`` twice (both sides of every joint at once)."""
        return np.tile(self.accel, 2)


class ShieldKit:
    """The filter, monitor and independent references of one cell (see the module docstring)."""

    def __init__(self, cell: CellConfig, *, path: str = "<cell>", text: str | None = None) -> None:
        self.cell = cell
        self.path = path
        self.text = text  # the cell file's text, embedded in counterexamples so that they replay alone
        self.filter = SafetyFilter.from_config(cell)
        self.reference = SafetyFilter.from_config(cell)  # only its limits' rows are ever read
        self.monitor = SafetyMonitor.from_config(cell)
        self.dt = 1.0 / float(cell.rates.control_hz)
        self.robot_names = [r.name for r in cell.robots]
        # only limits with general rows without slack are judged row by row (the soft ones may give way)
        self.has_hard_general = any(not lim.is_box and not lim.soft for lim in self.reference.limits)
        s = cell.safety
        self.models: dict[str, RobotModel] = {}
        self.joints: dict[str, JointEnvelope] = {}
        self.home: dict[str, np.ndarray] = {}
        self.tool_frames: dict[str, str] = {}
        for r in cell.robots:
            model = r.robot_model()
            lim = model.limits
            accel = np.broadcast_to(np.asarray(s.acceleration_limit, dtype=np.float64), lim.q_min.shape).copy()
            self.models[r.name] = model
            self.joints[r.name] = JointEnvelope(lim.q_min.copy(), lim.q_max.copy(), lim.q_min + s.position_margin,
                                                lim.q_max - s.position_margin, lim.qd_max * s.velocity_fraction,
                                                accel)
            self.tool_frames[r.name] = r.tool_frame
        self.sensors: list[tuple[str, str, str]] = [(f.name, f.robot, f.frame) for f in cell.force_sensors]
        envs = list(self.joints.values())
        self.flat = JointEnvelope(*(np.concatenate([getattr(e, k) for e in envs])
                                    for k in ("q_min", "q_max", "lower", "upper", "vmax", "accel")))
        self.offsets = np.cumsum([0] + [e.dof for e in envs[:-1]])  # where each arm starts in ``flat``
        self._placed: dict[str, bytes] = {}  # per robot: the q its model was last updated at
        self._tool_ids = {n: m.frame_id(self.tool_frames[n]) for n, m in self.models.items()}
        for r in cell.robots:
            env = self.joints[r.name]
            home = np.array(r.initial_q) if r.initial_q is not None else self._working_pose(r.name)
            self.home[r.name] = np.clip(home, env.lower, env.upper)
        caps = {n: iiwa_capsules(self.tool_frames[n]) for n in self.models}
        self._capsule_ids = {n: [m.frame_id(f) for c in caps[n] for f in (c.start, c.end)]
                             for n, m in self.models.items()}
        self._capsule_radii = {n: np.array([c.radius for c in caps[n]]) for n in self.models}
        self._capsule_pairs = {}  # per (a, b): gathers of [d1, d2, p1 - p2] per capsule pair, and its radii
        for a in self.models:
            for b in self.models:
                pairs = [(i, j) for i, ca in enumerate(caps[a]) for j, cb in enumerate(caps[b])
                         if ca.carrier is not None or cb.carrier is not None]
                ia, ib = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
                nb = 2 * len(caps[a])  # b's endpoints come after a's
                p1, q1, p2, q2 = 2 * ia, 2 * ia + 1, nb + 2 * ib, nb + 2 * ib + 1
                self._capsule_pairs[(a, b)] = (np.stack((q1, q2, p1), axis=1), np.stack((p1, p2, p2), axis=1),
                                               self._capsule_radii[a][ia] + self._capsule_radii[b][ib])

    # -- construction ---------------------------------------------------------------------------------
    @classmethod
    def from_path(cls, path: str | Path) -> ShieldKit:
        """Load and validate the cell file (``ConfigError`` if refused) and build its shield."""
        cell = load_cell_config(path)
        return cls(cell, path=str(path), text=Path(path).read_text(encoding="utf-8"))

    @classmethod
    def from_text(cls, text: str, path: str = "<cell>") -> ShieldKit:
        return cls(parse_cell_config(text, path), path=path, text=text)

    # -- facts ------------------------------------------------------------------------------------------
    @property
    def digest(self) -> str:
        """sha256 of the cell file's text (or of the validated config where there is no text)."""
        data = self.text if self.text is not None else self.cell.model_dump_json()
        return hashlib.sha256(data.encode("utf-8")).hexdigest()

    @property
    def user_limits(self) -> list[UserLimit]:
        """The cell's own limits (``safety.limits``) as the filter under test built them."""
        return [lim for lim in self.filter.limits if isinstance(lim, UserLimit)]

    def reset(self) -> None:
        """Forget the filter's and the monitor's memory, the solver's included: every case starts from the same
        shield, so that its result depends on its data alone (and a counterexample replays exactly)."""
        self.filter.reset()
        self.filter.qp.backend.forget()
        self.monitor.reset()

    # -- independent kinematics -------------------------------------------------------------------------
    def place(self, robot: str, q: np.ndarray) -> RobotModel:
        """The kit's own model of ``robot`` updated at ``q`` (skipped when it already is: rollouts ask for the
        same q twice per tick)."""
        model = self.models[robot]
        key = np.asarray(q, dtype=np.float64).tobytes()  # (bytes compare: a tenth of np.array_equal's cost)
        if self._placed.get(robot) != key:
            model.update(q)
            self._placed[robot] = key
        return model

    def _working_pose(self, robot: str, samples: int = 400) -> np.ndarray:
        """Where states are drawn around when the cell gives no ``initial_q``: of a fixed set of poses with
        every joint away from its limits, the one with the tool nearest the point of its workspace box closest
        to the robot's base (arms side by side then work apart); the middle of the ranges where there is no box."""
        env = self.joints[robot]
        mid, half = 0.5 * (env.lower + env.upper), 0.5 * (env.upper - env.lower)
        box = self.cell.safety.workspace.get(robot)
        if box is None:
            return mid
        lo, hi = np.array(box.min), np.array(box.max)
        target = np.clip(self.models[robot].base[:3, 3], lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
        rng = np.random.default_rng(0)
        best, score = mid, np.inf
        for _ in range(samples):
            q = mid + rng.uniform(-0.7, 0.7, env.dof) * half
            miss = float(np.linalg.norm(self.tool_position(robot, q) - target))
            if miss < score:
                best, score = q, miss
        for _ in range(100):  # then damped least squares onto the target, inside the joint ranges
            best = np.clip(best + self.tool_velocity_command(robot, best, target - self.tool_position(robot, best)),
                           mid - 0.8 * half, mid + 0.8 * half)
        return best

    def tool_position(self, robot: str, q: np.ndarray) -> np.ndarray:
        return self.place(robot, q).frame_position(self._tool_ids[robot])

    def tool_jacobian(self, robot: str, q: np.ndarray) -> np.ndarray:
        """Linear Jacobian (3, dof) of the tool point in world axes."""
        return self.place(robot, q).frame_jacobian(self._tool_ids[robot])[:3]

    def tool_velocity_command(self, robot: str, q: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Joint velocities that move the tool point at ``velocity`` (m/s): a nominal a policy might send
        (minimum norm, slightly damped so that a singular pose gives a large command, not an error)."""
        jac = self.tool_jacobian(robot, q)
        return jac.T @ _solve_spd3(jac @ jac.T, np.asarray(velocity, dtype=np.float64), 1e-4)

    def capsule_distance(self, a: str, b: str, q: Mapping[str, np.ndarray]) -> float:
        """Smallest surface distance between two arms' capsules, from the kit's own models (the shield's capsule
        geometry, docs/safety.md; static-static pairs excluded, as the shield does)."""
        pts = []
        for name in (a, b):
            model = self.place(name, q[name])
            oMf = model.data.oMf
            pts.append(np.array([oMf[i].translation for i in self._capsule_ids[name]]) @ model.base[:3, :3].T
                       + model.base[:3, 3])
        plus, minus, radii = self._capsule_pairs[(a, b)]
        points = np.concatenate(pts)  # a's endpoints (start, end per capsule), then b's
        return float((pair_distances(points[plus] - points[minus]) - radii).min())

    # -- rows, evaluated on the reference instance ------------------------------------------------------
    def general_rows(self, state: FilterState) -> list[tuple[Limit, Rows]]:
        """Every general (non-box) row of the cell at ``state``, from the second filter's limits (reset
        first: force filters start from the state's wrench, as the filter under test does after a reset)."""
        ref = self.reference
        ref.reset()
        for name, arm in ref.arms.items():
            arm.update(np.asarray(state.q[name], dtype=np.float64))
        prev = ref.layout.join({k: np.asarray(v, dtype=np.float64) for k, v in state.qd_prev.items()})
        ctx = TickContext(float(state.stamp), ref.dt, ref.arms, prev, state.wrenches or {})
        return [(lim, lim.rows(ctx)) for lim in ref.limits if not lim.is_box]

    def join(self, per_robot: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.reference.layout.join(dict(per_robot))


def _solve_spd3(m: np.ndarray, v: np.ndarray, damping: float) -> np.ndarray:
    """``(m + damping I)^-1 v`` for a symmetric positive semi-definite 3x3 ``m`` (Cramer's rule in floats:
    np.linalg.solve's checks cost ten times the arithmetic at this size)."""
    (a, b, c), (_, e, f), (_, _, i) = m.tolist()
    a, e, i = a + damping, e + damping, i + damping
    x, y, z = v.tolist()
    ca, cb, cc = e * i - f * f, c * f - b * i, b * f - c * e  # cofactors (symmetric)
    ce, cf, ci = a * i - c * c, b * c - a * f, a * e - b * b
    det = a * ca + b * cb + c * cc
    return np.array((ca * x + cb * y + cc * z, cb * x + ce * y + cf * z, cc * x + cf * y + ci * z)) / det
