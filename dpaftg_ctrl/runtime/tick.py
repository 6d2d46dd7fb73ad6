"""The control tick, the same in every mode (docs/architecture.md, "The control tick"):

read latest samples -> FastObservation -> policy.act -> shield filter -> shield monitor -> commands to robots
and grippers -> recorder rows -> telemetry.

:class:`ControlCore` owns the per-episode state of the fast loop (previous filtered command, the held action of
a slower ``act_hz``, the history for the slow loop, the latched stop). It never raises out of a tick: a policy,
filter or device failure becomes a :class:`~dpaftg_ctrl.types.SafetyEvent` and a controlled stop. Both runners
(lockstep and real time) start an episode with ``begin_episode`` and run each tick as ``sense_tick`` then
``step``; what they add around it is their own clock and planner.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dpaftg_ctrl.config.rates import integer_ratio
from dpaftg_ctrl.policy import Policy
from dpaftg_ctrl.runtime.history import SensorHistory
from dpaftg_ctrl.runtime.plan_buffer import PlanSlot
from dpaftg_ctrl.runtime.recorder import TickRecorder
from dpaftg_ctrl.runtime.shield import Shield
from dpaftg_ctrl.runtime.stats import TimingStats
from dpaftg_ctrl.types import (
    Action,
    FastObservation,
    GripperCommand,
    SafetyEvent,
    SafetyEventKind,
    Severity,
)

if TYPE_CHECKING:
    from dpaftg_ctrl.cell import Cell

__all__ = ["ControlCore", "TickInfo", "episode_attrs"]

log = logging.getLogger(__name__)
_perf = time.perf_counter
EPS = 1e-9  # time comparisons: "older than the limit" must not flip on rounding of k * dt
MAX_EVENTS_PER_KIND = 200  # per episode; further events of a kind are counted, not stored


@dataclass(frozen=True, slots=True)
class TickInfo:
    """What one control tick saw and did (given to ``on_tick`` and to telemetry)."""

    index: int
    t: float
    obs: FastObservation | None
    action: Action | None
    command: Mapping[str, np.ndarray]
    plan: PlanSlot | None
    events: tuple[SafetyEvent, ...] = ()
    stopped: bool = False
    filter_active: bool = False
    costs: Mapping[str, float] = field(default_factory=dict)
    shield_rows: tuple[str, ...] = ()  # the filter's active limits this tick (FilterResult.active)


def episode_attrs(cell: Cell, policy: Policy, seed: int) -> dict[str, Any]:
    """The attributes every recorded episode carries (recording contract)."""
    cfg = cell.config
    sim = cfg.simulation
    return {
        "cell": cfg.name, "policy": getattr(policy, "name", type(policy).__name__), "seed": int(seed),
        "shape": sim.workpiece if sim is not None else "", "robot_order": list(cell.robots),
        "dofs": [r.dof for r in cell.robots.values()], "force_sensor_order": list(cell.force_sensors),
        "camera_order": list(cell.cameras), "gripper_order": list(cell.grippers),
        "control_hz": cfg.rates.control_hz, "planner_hz": cfg.rates.planner_hz,
        "hidden": cell.hidden_parameters(), "phase_names": list(getattr(policy, "phase_names", []) or []),
    }


class ControlCore:
    """One cell's fast loop. ``sense_tick`` then ``step`` each tick; ``safe_stop`` on any STOP event."""

    def __init__(self, cell: Cell, policy: Policy, shield: Shield, *, recorder: TickRecorder | None = None,
                 telemetry: Any = None, stats: TimingStats | None = None, plan_timeout: float | None = None) -> None:
        if shield.filter is None or shield.monitor is None:
            raise ValueError("ControlCore needs a safety filter and a safety monitor")
        cfg = cell.config
        self.cell = cell
        self.policy = policy
        self.shield = shield
        self.safety_filter = shield.filter
        self.monitor = shield.monitor
        self.recorder = recorder
        self.telemetry = telemetry
        self.stats = stats or TimingStats()
        self.dt = 1.0 / cfg.rates.control_hz
        self.plan_timeout = float(plan_timeout if plan_timeout is not None else cfg.runtime.plan_timeout)
        self.robot_order: list[str] = list(cell.robots)
        self.sensor_order: list[str] = list(cell.force_sensors)
        self.gripper_order: list[str] = list(cell.grippers)
        self.dofs = {name: r.dof for name, r in cell.robots.items()}
        self.stale_joint = cfg.safety.stale_joint_s
        self.stale_force = cfg.safety.stale_force_s
        self.stale_gripper = cfg.safety.stale_gripper_s
        self._state_type = shield.filter.state_type
        req = policy.requirements
        self.requirements = req
        self.act_every = 1
        if req.act_hz is not None:
            n = integer_ratio(cfg.rates.control_hz, req.act_hz)
            if n is None:
                raise ValueError(f"policy act_hz {req.act_hz} must divide control_hz {cfg.rates.control_hz}")
            self.act_every = n
        self.history = SensorHistory(self.dofs, self.sensor_order, self.gripper_order,
                                     capacity=max(2, req.history_steps * req.history_stride + 1))
        self._estop = threading.Event()
        self._estop_reason = ""
        self._rows: tuple[str, ...] = ()  # the filter's active limits of the current tick
        self.events: list[SafetyEvent] = []
        self._event_counts: dict[SafetyEventKind, int] = {}
        self.suppressed_events = 0
        self.start(0.0)

    # -- episode ----------------------------------------------------------------------------------
    def begin_episode(self, seed: int, **record_attrs: Any) -> None:
        """A new episode for ``seed``: the cell opened, its world reset, the policy and the shield's
        per-episode state too (a runner reused for another episode must not judge its first tick by the last
        one's), the recording's attributes written and the fast loop's state cleared."""
        cell = self.cell
        if not cell.connected:
            cell.connect()
        cell.reset_world(seed)
        self.policy.reset(seed)
        self.shield.reset()
        if self.recorder is not None:
            self.recorder.attrs(**episode_attrs(cell, self.policy, seed), **record_attrs)
        self.start(cell.clock.now())

    def start(self, t0: float) -> None:
        self.t0 = t0
        self.stopped: SafetyEvent | None = None
        self._prev_cmd = {name: np.zeros(n) for name, n in self.dofs.items()}
        self._held: Action | None = None
        self._sent_gripper: dict[str, GripperCommand] = {}
        self.history.clear()
        self.events = []
        self._event_counts = {}
        self.suppressed_events = 0
        self._estop.clear()

    def reset_after_stop(self) -> None:
        """Leave the stopped state (the robots were stopped: the previous command is zero)."""
        self.stopped = None
        self._prev_cmd = {name: np.zeros(n) for name, n in self.dofs.items()}
        self._held = None

    def request_estop(self, reason: str = "e-stop") -> None:
        """From any thread: stop the devices now, and end the loop at its next tick with an ESTOP event."""
        self._estop_reason = reason
        self._estop.set()
        self.cell.stop()

    @property
    def estop_requested(self) -> bool:
        return self._estop.is_set()

    # -- events -----------------------------------------------------------------------------------
    def emit(self, event: SafetyEvent) -> None:
        n = self._event_counts.get(event.kind, 0)
        self._event_counts[event.kind] = n + 1
        if n >= MAX_EVENTS_PER_KIND and event.severity < Severity.STOP:
            self.suppressed_events += 1
            return
        self.events.append(event)
        if event.severity >= Severity.WARNING:
            log.log(logging.ERROR if event.severity >= Severity.STOP else logging.WARNING, "%s %s: %s",
                    event.kind.value, event.source, event.message)
        if self.recorder is not None:
            self.recorder.event(event)
        if self.telemetry is not None:
            self.telemetry.publish_event(event)

    def safe_stop(self, event: SafetyEvent) -> None:
        """Controlled stop of every robot and gripper; the loop ends (or holds) after this tick."""
        if self.stopped is None:
            self.stopped = event
        self.emit(event)
        self.cell.stop()

    # -- the tick ---------------------------------------------------------------------------------
    def sense_tick(self, now: float) -> tuple[FastObservation | None, float]:
        """A tick's first stage: sense, stop on a stale or failed device (None), else add the sample to the
        slow loop's history; with the stage's cost in seconds."""
        t_s = _perf()
        obs = self.sense(now)
        if not isinstance(obs, FastObservation):
            self.safe_stop(obs)
            return None, 0.0
        self.record_history(obs)
        return obs, _perf() - t_s

    def step(self, index: int, now: float, obs: FastObservation, slot: PlanSlot | None, sense_cost: float = 0.0,
             *, inbox_cost: float | None = None) -> TickInfo:
        """The rest of the tick (``control``), its costs added to the statistics (``account``)."""
        info = self.control(index, now, obs, slot, sense_cost, inbox_cost=inbox_cost)
        self.account(info)
        return info

    def sense(self, now: float) -> FastObservation | SafetyEvent:
        """The newest sample of every device, or a STALE_SENSOR / DEVICE_FAULT event."""
        try:
            joints = {}
            for name, robot in self.cell.robots.items():
                js = robot.read()
                if js is None or now - js.stamp > self.stale_joint + EPS:
                    return _stale(now, "robot", name, js, self.stale_joint)
                joints[name] = js
            wrenches = {}
            for name, sensor in self.cell.force_sensors.items():
                w = sensor.read()
                if w is None or now - w.stamp > self.stale_force + EPS:
                    return _stale(now, "force_sensor", name, w, self.stale_force)
                wrenches[name] = w
            grippers = {}
            for name, gripper in self.cell.grippers.items():
                gs = gripper.read()
                if gs is None or now - gs.stamp > self.stale_gripper + EPS:
                    return _stale(now, "gripper", name, gs, self.stale_gripper)
                grippers[name] = gs
        except Exception as exc:
            return SafetyEvent(now, SafetyEventKind.DEVICE_FAULT, Severity.STOP, "runtime",
                               f"reading the devices failed: {type(exc).__name__}: {exc}")
        # Stamped when the last device was read, not when the tick began: a sample that arrived while this thread
        # was reading (or preempted between the clock and the reads) is not "from the future". On a simulated
        # cell the clock stands still within a tick, so this is ``now``.
        return FastObservation(max(now, self.cell.clock.now()), joints, wrenches, grippers)

    def record_history(self, obs: FastObservation) -> None:
        self.history.append(obs.stamp, {r: js.q for r, js in obs.joints.items()},
                            {s: w.as_vector() for s, w in obs.wrenches.items()},
                            {g: gs.width for g, gs in obs.grippers.items()})

    def control(self, index: int, now: float, obs: FastObservation, slot: PlanSlot | None,
                sense_cost: float = 0.0, *, inbox_cost: float | None = None) -> TickInfo:
        """act -> filter -> monitor -> command -> record -> telemetry for one sensed observation.

        ``inbox_cost``: what taking in the bus's plans and e-stops cost before sensing (process mode); a stage
        of the tick's total, like record and telemetry, not of its control cost (sensors to commands)."""
        costs = {"sense": sense_cost} if inbox_cost is None else {"inbox": inbox_cost, "sense": sense_cost}
        n_events = len(self.events)
        t_a = _perf()
        command = self._prev_cmd
        action: Action | None = None
        active = False
        self._rows = ()
        if self._estop.is_set():
            self.safe_stop(SafetyEvent(now, SafetyEventKind.ESTOP, Severity.STOP, "bus", self._estop_reason))
        else:
            age = slot.age(now) if slot is not None else now - self.t0
            if age > self.plan_timeout + EPS:
                self.safe_stop(SafetyEvent(
                    now, SafetyEventKind.PLAN_TIMEOUT, Severity.STOP, "runtime",
                    f"newest plan is {age:.3f} s old (timeout {self.plan_timeout} s)"
                    if slot is not None else f"no plan within {self.plan_timeout} s",
                    {"age_s": age, "plan_version": slot.version if slot is not None else 0}))
            else:
                action = self._act(index, now, obs, slot)
        t_f = _perf()
        costs["act"] = t_f - t_a
        if action is not None and self.stopped is None:
            command, active = self._filter(now, obs, action)
        t_m = _perf()
        costs["filter"] = t_m - t_f
        if action is not None and self.stopped is None:
            try:
                for ev in self.monitor.check(obs, command):
                    if ev.severity >= Severity.STOP:
                        self.safe_stop(ev)
                    else:
                        self.emit(ev)
            except Exception as exc:
                self.safe_stop(SafetyEvent(now, SafetyEventKind.DEVICE_FAULT, Severity.STOP, "monitor",
                                           f"safety monitor raised {type(exc).__name__}: {exc}"))
        t_c = _perf()
        costs["monitor"] = t_c - t_m
        if action is not None and self.stopped is None:
            self._command(now, command, action)
        if self.stopped is not None:
            command = {name: np.zeros(n) for name, n in self.dofs.items()}
        self._prev_cmd = command
        t_r = _perf()
        costs["command"] = t_r - t_c
        costs["control"] = t_r - t_a + sense_cost
        info = TickInfo(index, now, obs, action, command, slot, tuple(self.events[n_events:]),
                        self.stopped is not None, active, costs, self._rows)
        if self.recorder is not None and action is not None:
            skill = slot.skill if slot is not None else -1
            self.recorder.control(now, obs, nominal=action.joint_velocities, command=command,
                                  gripper_cmd=action.gripper, phase=self._phase(slot), skill=skill)
            self.recorder.shield(now, self._rows)
        t_t = _perf()
        costs["record"] = t_t - t_r
        if self.telemetry is not None:
            self.telemetry.publish_tick(info)
        costs["telemetry"] = _perf() - t_t
        return info

    def account(self, info: TickInfo) -> None:
        """Add one tick's costs to the statistics (and the timing stream)."""
        stats = self.stats
        for name, value in info.costs.items():
            stats.add(name, value)
        stats.add("tick", sum(v for k, v in info.costs.items() if k != "control"))
        stats.ticks += 1
        if self.recorder is not None:
            self.recorder.timing(info.t, info.costs)

    # -- stages -----------------------------------------------------------------------------------
    def _act(self, index: int, now: float, obs: FastObservation, slot: PlanSlot | None) -> Action | None:
        if self._held is not None and index % self.act_every != 0:
            return self._held
        plan = slot.plan if slot is not None else None
        try:
            action = self.policy.act(plan, obs)
            why = self._check_action(action)
        except Exception as exc:
            why = f"policy.act raised {type(exc).__name__}: {exc}"
        if why is not None:
            self.safe_stop(SafetyEvent(now, SafetyEventKind.POLICY_ERROR, Severity.STOP, "policy", why))
            return None
        self._held = action
        return action

    def _check_action(self, action: Any) -> str | None:
        if not isinstance(action, Action):
            return f"policy.act returned {type(action).__name__}, not an Action"
        jv = action.joint_velocities
        if set(jv) != set(self.dofs):
            return f"action names robots {sorted(jv)}, the cell has {sorted(self.dofs)}"
        for name, n in self.dofs.items():
            if jv[name].shape != (n,):
                return f"action for '{name}' has shape {jv[name].shape}, expected ({n},)"
        unknown = set(action.gripper) - set(self.gripper_order)
        if unknown:
            return f"action commands unknown grippers {sorted(unknown)}"
        return None

    def _filter(self, now: float, obs: FastObservation, action: Action) -> tuple[dict[str, np.ndarray], bool]:
        state = self._state_type(stamp=obs.stamp, q={r: js.q for r, js in obs.joints.items()},
                                 qd_prev=dict(self._prev_cmd), wrenches=dict(obs.wrenches))
        try:
            result = self.safety_filter.filter(state, nominal=action.joint_velocities)
            command = {name: np.asarray(result.command[name], dtype=np.float64) for name in self.robot_order}
        except Exception as exc:
            self.safe_stop(SafetyEvent(now, SafetyEventKind.SOLVER_FAILURE, Severity.STOP, "safety_filter",
                                       f"safety filter raised {type(exc).__name__}: {exc}"))
            return self._prev_cmd, False
        for name, n in self.dofs.items():
            qd = command[name]
            if qd.shape != (n,) or not np.all(np.isfinite(qd)):
                self.safe_stop(SafetyEvent(now, SafetyEventKind.NON_FINITE_INPUT, Severity.STOP, "runtime",
                                           f"filtered command for '{name}' is not {n} finite values: {qd}"))
                return self._prev_cmd, False
        event = result.event
        if event is not None:
            if event.severity >= Severity.STOP:
                self.safe_stop(event)
            else:
                self.emit(event)
        self._rows = tuple(str(r) for r in result.active)
        return command, bool(result.active or result.modified)

    def _command(self, now: float, command: Mapping[str, np.ndarray], action: Action) -> None:
        try:
            for name, robot in self.cell.robots.items():
                robot.command_velocity(command[name])
            for name, wanted in action.gripper.items():
                gripper = self.cell.grippers[name]
                cmd = wanted
                if wanted.width > gripper.max_width:  # a policy asking for "wide open" gets the widest
                    cmd = GripperCommand(gripper.max_width, wanted.max_force)
                if self._sent_gripper.get(name) != cmd:
                    gripper.command(cmd)
                    self._sent_gripper[name] = cmd
        except Exception as exc:
            self.safe_stop(SafetyEvent(now, SafetyEventKind.DEVICE_FAULT, Severity.STOP, "runtime",
                                       f"commanding the devices failed: {type(exc).__name__}: {exc}"))

    def _phase(self, slot: PlanSlot | None) -> int:
        phase = getattr(self.policy, "phase", None)
        if phase is None and slot is not None and slot.plan.info:
            phase = slot.plan.info.get("phase")
        try:
            return -1 if phase is None else int(phase)
        except (TypeError, ValueError):
            return -1


def _stale(now: float, kind: str, name: str, sample: Any, limit: float) -> SafetyEvent:
    age = None if sample is None else now - sample.stamp
    what = "no sample" if sample is None else f"newest sample {age:.4f} s old"
    return SafetyEvent(now, SafetyEventKind.STALE_SENSOR, Severity.STOP, f"{kind}/{name}",
                       f"{kind} '{name}': {what} (limit {limit} s)", {"age_s": age, "limit_s": limit})
