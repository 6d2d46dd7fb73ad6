"""Test-only cell for the runtime tests: in-memory devices in a tiny "world", a test filter, test policies.

The devices follow tests/conformance/impl_memory.py; the world registers itself as the cell's ``stepper`` (as
the PyBullet world does) and integrates the commanded joint velocities.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from dpaftg_ctrl.config.cell import parse_cell_config
from dpaftg_ctrl.config.devices import CameraConfig, ForceSensorConfig, GripperConfig, RobotConfig
from dpaftg_ctrl.devices import Camera, ForceSensor, Gripper, LatestSample, Robot
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.registry import DriverSpec, Registry
from dpaftg_ctrl.types import (
    Action,
    Frame,
    GripperCommand,
    GripperState,
    Intrinsics,
    JointState,
    SafetyEvent,
    SafetyEventKind,
    Severity,
    Wrench,
)
from dpaftg_ctrl.world import WorldHooks

VEL_LIMIT = 1.5


class MemRobotConfig(RobotConfig):
    type: Literal["memory"] = "memory"


class MemSensorConfig(ForceSensorConfig):
    type: Literal["memory"] = "memory"


class MemCameraConfig(CameraConfig):
    type: Literal["memory"] = "memory"
    width: int = 16
    height: int = 12


class MemGripperConfig(GripperConfig):
    type: Literal["memory"] = "memory"


class MemWorld:
    """Steps every device; ``advance(dt)`` also advances the cell's SimClock (the stepper contract)."""

    def __init__(self, clock: Any) -> None:
        self.clock = clock
        self.devices: list[Any] = []
        self.rng = np.random.default_rng(0)
        self.frozen: set[str] = set()  # devices that stop producing samples
        self.closed = False
        self.reset_seeds: list[int] = []

    def advance(self, dt: float) -> None:
        self.clock.advance(dt)
        for dev in self.devices:
            if dev.name not in self.frozen:
                dev.step(dt)

    def episode_reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.reset_seeds.append(seed)

    def task_context(self) -> dict[str, Any]:
        return {"edge_xyz": [0.5, 0.0, 0.01]}

    def task_hidden(self) -> dict[str, Any]:
        return {}

    def task_signals(self) -> Any:
        raise NotImplementedError("the memory world has no task")

    def close(self) -> None:
        self.closed = True


def _world(ctx: Any) -> MemWorld:
    def build() -> MemWorld:
        world = MemWorld(ctx.clock)
        ctx.offer_world(WorldHooks(world, world.episode_reset, world.task_context, world.task_hidden,
                                   world.task_signals))
        return world

    return ctx.shared("world", build)


class MemRobot(Robot):
    def __init__(self, cfg: MemRobotConfig, ctx: Any) -> None:
        super().__init__(cfg.name, ctx.clock, 7, np.full(7, VEL_LIMIT))
        self.q = np.array(cfg.initial_q) if cfg.initial_q is not None else np.zeros(7)
        self.qd = np.zeros(7)
        self.latest: LatestSample[JointState] = LatestSample()
        self.commands: list[np.ndarray] = []
        self.stops = 0
        _world(ctx).devices.append(self)

    def _open(self) -> None:
        self.latest.put(JointState(self.clock.now(), self.q, self.qd))

    def _close(self) -> None:
        self.qd = np.zeros(7)

    def step(self, dt: float) -> None:
        self.q = self.q + self.qd * dt
        if self.connected:
            self.latest.put(JointState(self.clock.now(), self.q, self.qd))

    def _read(self) -> JointState | None:
        return self.latest.get()

    def _command_velocity(self, qd: np.ndarray) -> None:
        self.qd = np.array(qd)
        self.commands.append(self.qd)

    def _stop(self) -> None:
        self.stops += 1
        self.qd = np.zeros(7)


class MemSensor(ForceSensor):
    def __init__(self, cfg: MemSensorConfig, ctx: Any) -> None:
        super().__init__(cfg.name, ctx.clock)
        self.world = _world(ctx)
        self.world.devices.append(self)
        self.load = np.array([1.0, -2.0, 3.0, 0.1, 0.2, 0.3])
        self.latest: LatestSample[Wrench] = LatestSample()

    def _open(self) -> None:
        self.latest.put(Wrench.from_vector(self.clock.now(), self.load))

    def _close(self) -> None:
        pass

    def step(self, dt: float) -> None:
        noise = self.world.rng.normal(0, 0.1, 6)
        self.latest.put(Wrench.from_vector(self.clock.now(), self.load + noise))
        self.samples.put(self.latest.get())  # every sample, for drain() (the recorder's native-rate stream)

    def _read(self) -> Wrench | None:
        return self.latest.get()

    def _tare(self) -> None:
        pass


class MemCamera(Camera):
    def __init__(self, cfg: MemCameraConfig, ctx: Any) -> None:
        super().__init__(cfg.name, ctx.clock, cfg.width, cfg.height)
        self.reads = 0
        _world(ctx)

    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def _read(self) -> Frame:  # rendered on demand, like the simulated cameras
        self.reads += 1
        img = np.full((self.height, self.width, 3), self.reads % 255, dtype=np.uint8)
        return Frame(self.clock.now(), img, Intrinsics(self.width, self.height, 20, 20, 8, 6),
                     frame_number=self.reads)


class MemGripper(Gripper):
    def __init__(self, cfg: MemGripperConfig, ctx: Any) -> None:
        super().__init__(cfg.name, ctx.clock, cfg.max_width)
        self.width = cfg.max_width
        self.target = cfg.max_width
        self.latest: LatestSample[GripperState] = LatestSample()
        self.commands: list[GripperCommand] = []
        _world(ctx).devices.append(self)

    def _open(self) -> None:
        self.latest.put(GripperState(self.clock.now(), self.width))

    def _close(self) -> None:
        pass

    def step(self, dt: float) -> None:
        self.width += float(np.clip(self.target - self.width, -0.1 * dt, 0.1 * dt))
        self.latest.put(GripperState(self.clock.now(), self.width))

    def _read(self) -> GripperState | None:
        return self.latest.get()

    def _command(self, cmd: GripperCommand) -> None:
        self.target = cmd.width
        self.commands.append(cmd)

    def _stop(self) -> None:
        self.target = self.width


def registry() -> Registry:
    return Registry([
        DriverSpec("robot", "memory", MemRobotConfig, MemRobot),
        DriverSpec("force_sensor", "memory", MemSensorConfig, MemSensor),
        DriverSpec("camera", "memory", MemCameraConfig, MemCamera),
        DriverSpec("gripper", "memory", MemGripperConfig, MemGripper),
    ], load_entry_points=False)


CELL_YAML = """
name: mem_cell
rates: {{control_hz: 60, planner_hz: 5}}
robots:
  - {{name: chisel_arm, type: memory, initial_q: [0, 0.5, 0, -1.2, 0, 1.0, 0]}}
  - {{name: gripper_arm, type: memory, initial_q: [0, 0.5, 0, -1.2, 0, 1.0, 0]}}
force_sensors:
  - {{name: chisel_ft, type: memory, robot: chisel_arm}}
cameras:
  - {{name: wrist, type: memory, mount: chisel_arm}}
grippers:
  - {{name: gripper, type: memory, robot: gripper_arm}}
runtime: {{mode: {mode}, plan_timeout: {timeout}}}
safety: {{}}  # memory robots are not pybullet: a non-simulated cell states its safety section
"""


def cell_config(mode: str = "lockstep", timeout: float = 0.6) -> Any:
    from dpaftg_ctrl.cell import Cell  # noqa: F401 - the module must import cleanly

    return parse_cell_config(CELL_YAML.format(mode=mode, timeout=timeout), registry=registry())


def make_cell(mode: str = "lockstep", timeout: float = 0.6, clock: Any = None) -> Any:
    from dpaftg_ctrl.cell import Cell

    return Cell.from_config(cell_config(mode, timeout), registry=registry(), clock=clock)


# -- a test-only safety shield ----------------------------------------------------------------------------
@dataclass
class FilterState:
    stamp: float
    q: dict
    qd_prev: dict
    wrenches: dict


@dataclass
class FilterResult:
    command: dict
    modified: bool = False
    active: tuple[str, ...] = ()
    event: SafetyEvent | None = None
    braking: bool = False
    solve_time_s: float = 0.0


class ClipFilter:
    """Clips each joint velocity to 0.8 of the limit (the real filter is a QP in dpaftg_ctrl.safety)."""

    state_type = FilterState

    def __init__(self) -> None:
        self.calls = 0
        self.resets = 0
        self.fail_at: int | None = None

    def reset(self) -> None:
        self.resets += 1

    def filter(self, state: FilterState, nominal: dict) -> FilterResult:
        self.calls += 1
        if self.fail_at is not None and self.calls >= self.fail_at:
            raise RuntimeError("solver exploded")
        cmd = {k: np.clip(v, -0.8 * VEL_LIMIT, 0.8 * VEL_LIMIT) for k, v in nominal.items()}
        modified = any(not np.array_equal(cmd[k], nominal[k]) for k in nominal)
        return FilterResult(cmd, modified=modified, active=("velocity",) if modified else ())

    def brake(self, state: FilterState) -> FilterResult:
        return FilterResult({k: np.zeros_like(v) for k, v in state.qd_prev.items()}, braking=True)


class ForceMonitor:
    """Stops above a force threshold (the real monitor lives in dpaftg_ctrl.safety)."""

    def __init__(self, force_abort: float = 60.0) -> None:
        self.force_abort = force_abort
        self.log: list[str] = []  # "reset" / "check", in call order

    def reset(self) -> None:
        self.log.append("reset")

    def check(self, obs: Any, command: dict) -> list[SafetyEvent]:
        if not self.log or self.log[-1] != "check":
            self.log.append("check")  # one entry per run of checks
        for name, w in obs.wrenches.items():
            if w.force_norm > self.force_abort:
                return [SafetyEvent(obs.stamp, SafetyEventKind.FORCE_ABORT, Severity.STOP, name,
                                    f"|F| {w.force_norm:.1f} N above {self.force_abort} N")]
        return []


# -- test policies -----------------------------------------------------------------------------------------
@dataclass
class SinePolicy(Policy):
    """Plans a skill index and an amplitude from the joint history; acts with a sine of the plan's amplitude."""

    cameras: tuple[str, ...] = ()
    act_hz: float | None = None
    name: str = "sine"
    plans: list[Any] = field(default_factory=list)
    acts: list[Any] = field(default_factory=list)
    fail: str = ""  # "raise", "nan", "act_raise", "act_nan"
    fail_after: int = 0
    phase_names: tuple[str, ...] = ("approach", "work")

    @property
    def requirements(self) -> PolicyRequirements:
        return PolicyRequirements(cameras=self.cameras, history_steps=6, history_stride=2, act_hz=self.act_hz,
                                  needs_context=True)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.plans.clear()
        self.acts.clear()

    def plan(self, slow_obs: Any) -> Plan:
        n = len(self.plans)
        self.plans.append(slow_obs)
        if self.fail == "raise" and n >= self.fail_after:
            raise RuntimeError("planner broke")
        amp = 0.2 + 0.1 * float(self.rng.random())
        payload = np.array([amp, float(np.mean(slow_obs.joint_history["chisel_arm"]))])
        if self.fail == "nan" and n >= self.fail_after:
            payload[0] = np.nan
        return Plan(slow_obs.stamp, payload, {"skill": n % 4, "phase": n % 2})

    def act(self, plan: Plan | None, fast_obs: Any) -> Action:
        self.acts.append((fast_obs.stamp, None if plan is None else plan.stamp))
        if self.fail == "act_raise" and len(self.acts) > self.fail_after:
            raise ValueError("act broke")
        amp = 0.0 if plan is None else plan.payload[0]
        v = np.full(7, amp * np.sin(2 * np.pi * 2.0 * fast_obs.stamp))
        if self.fail == "act_nan" and len(self.acts) > self.fail_after:
            return Action({"chisel_arm": v, "gripper_arm": v})  # unreachable: Action refuses NaN below
        return Action({"chisel_arm": v, "gripper_arm": -v}, {"gripper": GripperCommand(0.04 if amp else 0.08)})


class MemoryWriter:
    """An EpisodeWriter-like sink for the tests that do not need zarr."""

    def __init__(self) -> None:
        self.rows: dict[str, list[dict]] = {}
        self.attrs: dict[str, Any] = {}
        self.events: list[dict] = []
        self.closed = False

    def append(self, stream: str, t: float, **fields: Any) -> None:
        self.rows.setdefault(stream, []).append({"t": t, **fields})

    def add_event(self, event: dict) -> None:
        self.events.append(event)

    def set_attrs(self, **kw: Any) -> None:
        self.attrs.update(kw)

    def close(self, complete: bool = True, **kw: Any) -> None:
        self.attrs.update(kw, complete=complete)
        self.closed = True
