"""``dpaftg bench safety``: time the whole filter call per backend on the two-arm cell, check its outputs.

Two sets of states, the same for every backend:

- *trajectory*: closed-loop rollouts at the control rate. A nominal "policy" steers each arm toward random
  joint targets (some near or beyond the limits) at up to the velocity limit, plus noise; the chisel tip
  meets a stiff horizontal surface (5 kN/m) whose reaction is what the F/T sensor reads; the measured q is the
  integrated filtered command plus encoder noise. The solver warm-starts from the previous tick as in use.
- *random*: independent states: q uniform in the margin-shrunk limits, a previous command uniform in what the
  limits allowed there, a nominal command uniform in +-1.5x the velocity limit, a random 0-45 N wrench.

Per backend and set: median and p99 of the whole ``filter`` call (kinematics + rows + solve + checks), the
largest violation of any hard row (velocity, acceleration, position/braking), evaluated independently here
with plain numpy from the config, the share of commands that differ from the nominal, and the share braked.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.safety.filter import FilterState, SafetyFilter
from dpaftg_ctrl.types import Wrench

__all__ = ["HardLimits", "Sample", "format_report", "random_samples", "run_benchmark", "trajectory_samples"]

SURFACE_HEIGHT = 0.15  # m, world z of the stiff surface under the chisel tip
SURFACE_STIFFNESS = 5000.0  # N/m
EPISODE_TICKS = 600


@dataclass(frozen=True)
class Sample:
    state: FilterState
    nominal: dict[str, np.ndarray]


class HardLimits:
    """The hard rows recomputed from the config alone, to check outputs independently of the filter."""

    def __init__(self, cell: CellConfig) -> None:
        s = cell.safety
        self.dt = 1.0 / cell.rates.control_hz
        self.per_robot = {}
        for r in cell.robots:
            lim = r.robot_model(placed=False).limits
            accel = np.broadcast_to(np.asarray(s.acceleration_limit, dtype=np.float64), lim.q_min.shape)
            self.per_robot[r.name] = (lim.q_min + s.position_margin, lim.q_max - s.position_margin,
                                      lim.qd_max * s.velocity_fraction, accel)

    def violation(self, state: FilterState, command: dict[str, np.ndarray]) -> tuple[float, float]:
        """(largest excess over a position/braking or velocity row, largest excess over accel * dt)."""
        worst = worst_accel = 0.0
        for name, (lower, upper, vmax, accel) in self.per_robot.items():
            v, q, prev = command[name], state.q[name], state.qd_prev[name]
            dt = self.dt
            hi, lo = _position_bound(upper - q, accel, dt), -_position_bound(q - lower, accel, dt)
            excess = [np.abs(v) - vmax, v - hi, lo - v]
            worst = max(worst, float(np.max(np.concatenate(excess))))
            worst_accel = max(worst_accel, float(np.max(np.abs(v - prev) - accel * dt)))
        return worst, worst_accel


def _position_bound(d: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
    """The position row toward a limit ``d`` away, written out independently of the limit class: the discrete
    braking bound, at least 0 inside the limit; beyond it a return of min(a dt / 2, -d / dt)."""
    inside = np.maximum(np.sqrt(np.maximum(8 * accel * d, 0)) / 2 - accel * dt / 2, 0.0)
    beyond = -np.minimum(accel * dt / 2, -d / dt)
    return np.where(d >= 0, inside, beyond)


def _models(cell: CellConfig) -> dict[str, RobotModel]:
    return {r.name: r.robot_model() for r in cell.robots}


def _surface_wrench(model: RobotModel, sensor_frame: str, tip_frame: str, stamp: float,
                    rng: np.random.Generator) -> Wrench:
    """Reaction of the stiff surface on the tool tip, expressed in the sensor frame, with sensor noise."""
    pose = model.frame_pose(sensor_frame)
    depth = SURFACE_HEIGHT - model.frame_position(tip_frame)[2]
    force_world = np.array([0.0, 0.0, SURFACE_STIFFNESS * max(depth, 0.0)])
    return Wrench(stamp, pose[:3, :3].T @ force_world + rng.normal(0.0, 0.05, 3), np.zeros(3))


def trajectory_samples(cell: CellConfig, count: int, seed: int = 0, backend: str = "daqp") -> list[Sample]:
    """Closed-loop states, rolled out with a filter of ``backend`` (the states are then replayed for every
    backend: the same inputs, so the figures compare)."""
    rng = np.random.default_rng(seed)
    filt = SafetyFilter.from_config(cell, backend=backend)
    models = _models(cell)
    sensors = [(s.name, s.robot, s.frame) for s in cell.force_sensors]
    tools = {r.name: r.tool_frame for r in cell.robots}
    dt = filt.dt
    out: list[Sample] = []
    q: dict[str, np.ndarray] = {}
    prev: dict[str, np.ndarray] = {}
    target: dict[str, np.ndarray] = {}
    for k in range(count):
        if k % EPISODE_TICKS == 0:
            filt.reset()
            for r in cell.robots:
                base = np.array(r.initial_q) if r.initial_q is not None else np.zeros(models[r.name].dof)
                q[r.name] = base + rng.normal(0.0, 0.1, base.shape)
                lim = filt.brakes[r.name].position
                q[r.name] = np.clip(q[r.name], lim.lower + 0.05, lim.upper - 0.05)
                prev[r.name] = np.zeros_like(q[r.name])
            for _, robot, _ in sensors:  # start with the tool above the surface
                models[robot].update(q[robot])
                if models[robot].frame_position(tools[robot])[2] < SURFACE_HEIGHT + 0.02:
                    q[robot] = np.array(cell.robot(robot).initial_q or np.zeros(models[robot].dof))
        for r in cell.robots:
            name = r.name
            if k % 120 == 0 or name not in target:
                lim = filt.brakes[name].position
                home = np.array(r.initial_q) if r.initial_q is not None else np.zeros(lim.count)
                target[name] = home + rng.uniform(-0.35, 0.35, home.shape)
                if rng.random() < 0.2:  # now and then one joint is sent to (and past) its limit
                    j = int(rng.integers(lim.count))
                    target[name][j] = (lim.upper[j] if rng.random() < 0.5 else lim.lower[j]) + rng.normal(0, 0.1)
        stamp = k * dt
        wrenches = {}
        for sensor, robot, frame in sensors:
            models[robot].update(q[robot])
            wrenches[sensor] = _surface_wrench(models[robot], frame, tools[robot], stamp, rng)
        nominal = {}
        for name, qa in q.items():
            vmax = filt.brakes[name].velocity.hi
            nominal[name] = np.clip(1.5 * (target[name] - qa), -vmax, vmax) + rng.normal(0.0, 0.05, vmax.shape)
        state = FilterState(stamp, {n: v.copy() for n, v in q.items()}, {n: v.copy() for n, v in prev.items()},
                            wrenches)
        out.append(Sample(state, nominal))
        result = filt.filter(state, nominal)
        prev = result.command
        q = {n: q[n] + prev[n] * dt + rng.normal(0.0, 2e-5, q[n].shape) for n in q}
    return out


def random_samples(cell: CellConfig, count: int, seed: int = 1) -> list[Sample]:
    """Independent states (see the module docstring); stamps 1 s apart so no force filter memory links them."""
    rng = np.random.default_rng(seed)
    filt = SafetyFilter.from_config(cell, backend="daqp")  # only for its limit objects
    out = []
    for k in range(count):
        q, prev, nominal = {}, {}, {}
        for name, brake in filt.brakes.items():
            pos, vel = brake.position, brake.velocity
            q[name] = rng.uniform(pos.lower, pos.upper)
            lo, hi = pos.bounds(q[name], filt.dt)
            lo, hi = np.maximum(lo, vel.lo), np.minimum(hi, vel.hi)
            prev[name] = rng.uniform(np.minimum(lo, hi), hi)
            nominal[name] = rng.uniform(-1.5 * vel.hi, 1.5 * vel.hi)
        wrenches = {}
        for s in cell.force_sensors:
            direction = rng.normal(size=3)
            force = direction / np.linalg.norm(direction) * rng.uniform(0.0, 45.0)
            wrenches[s.name] = Wrench(float(k), force, np.zeros(3))
        out.append(Sample(FilterState(float(k), q, prev, wrenches), nominal))
    return out


def measure(filt: SafetyFilter, samples: Sequence[Sample], limits: HardLimits) -> dict[str, float]:
    times = np.empty(len(samples))
    worst = worst_accel = worst_soft = 0.0
    modified = braking = 0
    for i, sample in enumerate(samples):
        t0 = time.perf_counter()
        result = filt.filter(sample.state, sample.nominal)
        times[i] = time.perf_counter() - t0
        hard, accel = limits.violation(sample.state, result.command)
        worst, worst_accel = max(worst, hard), max(worst_accel, accel)
        worst_soft = max(worst_soft, result.soft_violation)
        modified += result.modified
        braking += result.braking
    n = max(len(samples), 1)
    return {"median_us": float(np.median(times) * 1e6), "p99_us": float(np.percentile(times, 99) * 1e6),
            "max_violation": max(worst, 0.0), "modified_share": modified / n, "braking_share": braking / n,
            "max_accel_excess": max(worst_accel, 0.0), "max_soft_violation": worst_soft, "samples": len(samples)}


def run_benchmark(cell: CellConfig, samples: int = 10_000, backends: Sequence[str] = ("osqp", "daqp", "quadprog"),
                  seed: int = 0) -> dict:
    trajectory = trajectory_samples(cell, samples, seed)
    random = random_samples(cell, samples, seed + 1)
    limits = HardLimits(cell)
    report: dict = {"cell": cell.name, "control_hz": cell.rates.control_hz, "samples": samples, "backends": {}}
    for name in backends:
        filt = SafetyFilter.from_config(cell, backend=name)
        entry = {}
        for label, states in (("trajectory", trajectory), ("random", random)):
            filt.reset()
            entry[label] = measure(filt, states, limits)
        report["backends"][name] = entry
    return report


def format_report(report: dict) -> str:
    """A fixed-width table of the benchmark figures."""
    lines = [f"safety filter, cell {report['cell']} at {report['control_hz']:g} Hz, {report['samples']} states per "
             "set, whole filter call (kinematics + rows + solve + checks)",
             f"{'backend':<10}{'set':<12}{'median us':>10}{'p99 us':>10}{'max viol':>11}{'modified':>10}"
             f"{'braking':>9}{'accel exc':>11}{'soft viol':>11}"]
    for name, entry in report["backends"].items():
        for label, m in entry.items():
            lines.append(f"{name:<10}{label:<12}{m['median_us']:>10.1f}{m['p99_us']:>10.1f}"
                         f"{m['max_violation']:>11.2e}{m['modified_share']:>10.3f}{m['braking_share']:>9.4f}"
                         f"{m['max_accel_excess']:>11.2e}{m['max_soft_violation']:>11.2e}")
    return "\n".join(lines)
