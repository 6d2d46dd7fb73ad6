"""Planner and control split over zenoh (two sessions on TCP loopback, as two processes would be)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from test_runtime_support import ClipFilter, ForceMonitor, SinePolicy, cell_config, make_cell

from dpaftg_ctrl.bus.codec import EStopMsg, PlanMsg
from dpaftg_ctrl.bus.control import ControlNode
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.bus.nodes import PlannerNode
from dpaftg_ctrl.bus.session import free_tcp_endpoint, open_session, zenoh_config
from dpaftg_ctrl.bus.telemetry import ControlTelemetry
from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.policy import Plan
from dpaftg_ctrl.runtime.tick import TickInfo
from dpaftg_ctrl.types import FastObservation, GripperState, JointState, SafetyEvent, SafetyEventKind, Severity, Wrench

DT = 1 / 60


def _open_pair():
    cfg = cell_config(mode="process")
    endpoint = free_tcp_endpoint()
    opened: list = []

    def planner_session():
        s = open_session(cfg.bus, listen=(), connect=(endpoint,))
        opened.append(s)
        return s

    return cfg, endpoint, opened, planner_session


@pytest.fixture(params=["in_process", "bridge"])
def sessions(request):
    """(control side, planner session factory): the control node subscribes in this process, or its zenoh
    session lives in a bus bridge process (the default of ``bus.io_process``)."""
    cfg, endpoint, opened, planner_session = _open_pair()
    if request.param == "bridge":
        control = ("bridge", endpoint)
    else:
        control = open_session(cfg.bus, listen=(endpoint,), connect=())
        opened.append(control)
    yield control, planner_session
    for s in reversed(opened):
        s.close()


@pytest.fixture
def plain_sessions():
    cfg, endpoint, opened, planner_session = _open_pair()
    control = open_session(cfg.bus, listen=(endpoint,), connect=())
    opened.append(control)
    yield control, planner_session
    for s in reversed(opened):
        s.close()


def start_planner(session, policy=None) -> tuple[PlannerNode, threading.Thread]:
    cfg = cell_config(mode="process")
    policy = policy or SinePolicy()
    policy.reset(0)
    node = PlannerNode(session, Keys(cfg.bus.key_prefix, cfg.name), cfg, policy, {},
                       dofs={"chisel_arm": 7, "gripper_arm": 7})
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    return node, thread


def control_node(control, timeout=0.6):
    cell = make_cell(mode="process", timeout=timeout, clock=SimClock())
    if isinstance(control, tuple):  # a bus bridge process listening on the endpoint
        node = ControlNode.create(cell, SinePolicy(), None, safety_filter=ClipFilter(), monitor=ForceMonitor(),
                                  listen=(control[1],), connect=())
        return cell, node
    return cell, ControlNode.create(cell, SinePolicy(), control, safety_filter=ClipFilter(), monitor=ForceMonitor())


def test_default_bus_config_is_loopback_peer_without_multicast() -> None:
    cfg = zenoh_config(cell_config().bus)
    assert cfg["mode"] == "peer" and cfg["scouting"]["multicast"]["enabled"] is False
    assert cfg["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]


def test_plans_cross_the_bus_and_drive_the_control_loop(sessions) -> None:
    control, planner_session = sessions
    cell, node = control_node(control)
    planner, thread = start_planner(planner_session())
    try:
        with cell:
            res = node.runner.run(2.0, seed=0)
    finally:
        planner.stop()
        thread.join(2)
        node.close()
    assert node.plans.received >= 4 and node.plans.refused == 0
    assert res.ticks >= 100 and not res.aborted, res.abort_reason
    handover = node.plans.handover.summary(1e3)
    assert 0 < handover["p50"] < 50
    # with a bridge the loop takes plans in itself: a stage of its own, in the tick's total but not in its
    # control cost (sensors to commands)
    stages = res.stats["stage_cost_us"]
    assert ("inbox" in stages) == isinstance(control, tuple)
    if "inbox" in stages:
        assert stages["inbox"]["n"] == res.ticks
        assert res.stats["tick_total_us"]["max"] >= res.stats["tick_cost_us"]["max"]
    # the planner's history came from the control node's telemetry
    assert planner.history.window(6, 2)[1]["chisel_arm"].shape == (6, 7)
    # and its task context (the policy needs one) from the control node's task messages
    assert planner.policy.plans and all(obs.context == {"edge_xyz": [0.5, 0.0, 0.01]} for obs in planner.policy.plans)


def test_a_context_needing_planner_waits_for_the_task_context(plain_sessions) -> None:
    control, planner_session = plain_sessions
    cfg = cell_config(mode="process")
    policy = SinePolicy()
    policy.reset(0)
    node = PlannerNode(planner_session(), Keys(cfg.bus.key_prefix, cfg.name), cfg, policy, {},
                       dofs={"chisel_arm": 7, "gripper_arm": 7})
    keys = Keys(cfg.bus.key_prefix, cfg.name)
    telemetry = ControlTelemetry(control, keys, ["chisel_arm", "gripper_arm"], ["chisel_ft"], ["gripper"],
                                 threaded=False)
    try:
        obs = _fake_obs(0.5)
        deadline = time.monotonic() + 5
        while not len(node.history) and time.monotonic() < deadline:  # telemetry, but no task context yet
            telemetry.publish_tick(TickInfo(1, 0.5, obs, None, {n: np.zeros(7) for n in obs.joints}, None))
            time.sleep(0.02)
        assert len(node.history) and not node.plan_once() and policy.plans == []
        telemetry.publish_task(0.5, {"edge_xyz": [0.5, 0.0, 0.01]})
        deadline = time.monotonic() + 5
        while not node.plan_once() and time.monotonic() < deadline:
            telemetry.publish_tick(TickInfo(2, 0.52, _fake_obs(0.52), None, {n: np.zeros(7) for n in obs.joints},
                                            None))
            time.sleep(0.02)
        assert policy.plans[-1].context == {"edge_xyz": [0.5, 0.0, 0.01]}
    finally:
        node.close()
        telemetry.close()


def _fake_obs(t: float) -> FastObservation:
    js = JointState(t, np.zeros(7), np.zeros(7))
    return FastObservation(t, {"chisel_arm": js, "gripper_arm": js}, {"chisel_ft": Wrench(t, np.zeros(3), np.zeros(3))},
                           {"gripper": GripperState(t, 0.08)})


def test_planner_node_disappears_then_returns(sessions) -> None:
    control, planner_session = sessions
    cell, node = control_node(control, timeout=0.4)
    planner, _thread = start_planner(planner_session())
    marks: dict[str, float] = {}
    replacement: list = []

    def on_tick(info):
        if info.t > 0.8 and "gone" not in marks:
            marks["gone"] = info.t
            planner.stop()
        return False

    def revive():
        while "gone" not in marks:
            time.sleep(0.01)
        time.sleep(1.0)
        replacement.append(start_planner(planner_session()))

    reviver = threading.Thread(target=revive, daemon=True)
    reviver.start()
    try:
        with cell:
            res = node.runner.run(3.5, seed=0, on_tick=on_tick)
    finally:
        reviver.join(3)
        for p, t in replacement:
            p.stop()
            t.join(2)
        node.close()
    kinds = [(e.kind, e.severity.name) for e in res.events]
    assert (SafetyEventKind.PLAN_TIMEOUT, "STOP") in kinds  # stopped safely when the plans ended
    assert res.extra["resumes"] >= 1  # and went on when the planner came back
    assert (SafetyEventKind.PLAN_TIMEOUT, "INFO") in kinds
    assert cell.robots["chisel_arm"].stops >= 1


def test_estop_message_stops_within_one_tick(sessions) -> None:
    control, planner_session = sessions
    cell, node = control_node(control)
    other = planner_session()
    planner, thread = start_planner(other)
    keys = Keys("dpaftg", "mem_cell")
    pub = other.declare_publisher(keys.estop)
    sent = {}

    def on_tick(info):
        if info.t > 1.0 and "t" not in sent:
            sent["t"] = info.t
            pub.put(EStopMsg(1, info.t, True, "red button").encode())
        return False

    try:
        with cell:
            res = node.runner.run(3.0, seed=0, on_tick=on_tick)
            stops = cell.robots["chisel_arm"].stops
    finally:
        planner.stop()
        thread.join(2)
        node.close()
    ev = res.events[-1]
    assert res.aborted and ev.kind is SafetyEventKind.ESTOP
    assert ev.stamp - sent["t"] <= 2 * DT + 1e-6
    assert stops >= 1


def test_bad_plans_from_the_bus_are_refused(sessions) -> None:
    control, planner_session = sessions
    cell, node = control_node(control)
    other = planner_session()
    pub = other.declare_publisher(Keys("dpaftg", "mem_cell").plan)
    base = time.time_ns() // 1000

    def on_tick(info):
        if info.index == 10:
            pub.put(PlanMsg(base + 1, info.t, np.array([0.2, 0.0])).encode())
        if info.index == 20:
            raw = bytearray(PlanMsg(base + 2, info.t, np.array([0.2, 0.0])).encode())
            raw[-8:] = np.array([np.nan]).tobytes()
            pub.put(bytes(raw))  # NaN payload
            pub.put(PlanMsg(base + 3, info.t + 5.0, np.array([0.2, 0.0])).encode())  # from the future
            pub.put(PlanMsg(base + 4, info.t, np.zeros(3)).encode())  # another shape
            pub.put(PlanMsg(base + 1, info.t, np.array([0.2, 0.0])).encode())  # replayed sequence
        return False

    try:
        with cell:
            node.runner.run(0.6, seed=0, on_tick=on_tick)
    finally:
        node.close()
    assert node.plans.received == 1
    assert node.plans.refused == 4


def test_telemetry_queue_drops_ticks_but_never_events_when_the_bus_lags(plain_sessions) -> None:
    control, _ = plain_sessions
    cfg = cell_config(mode="process")
    telemetry = ControlTelemetry(control, Keys(cfg.bus.key_prefix, cfg.name), ["chisel_arm"], [], [], queue_ticks=2)
    published: list[str] = []
    gate = threading.Event()

    def slow_publish(what, seq, item, holding):  # a bus that does not take anything until the gate opens
        gate.wait(5.0)
        published.append(what)

    telemetry._publish = slow_publish
    obs = _fake_obs(0.1)
    try:
        for k in range(20):
            telemetry.publish_tick(TickInfo(k, 0.1, obs, None, {"chisel_arm": np.zeros(7)}, None))
        telemetry.publish_event(SafetyEvent(0.1, SafetyEventKind.FORCE_ABORT, Severity.STOP, "test", "kept"))
        assert published == []  # the caller never waited for the bus
        assert telemetry.dropped >= 17  # one in the publisher's hands, two queued, the rest dropped
        gate.set()
        assert telemetry.flush(5.0)
        assert "event" in published and published.count("tick") == 20 - telemetry.dropped
    finally:
        telemetry.close()


def test_bridge_death_stops_the_arms_at_the_plan_timeout() -> None:
    _cfg, endpoint, opened, planner_session = _open_pair()
    cell, node = control_node(("bridge", endpoint), timeout=0.4)
    planner, thread = start_planner(planner_session())
    killed: dict[str, float] = {}

    def on_tick(info):
        if info.t > 1.0 and "t" not in killed:
            killed["t"] = info.t
            node.telemetry._proc.kill()
        return False

    try:
        with cell:
            res = node.runner.run(3.0, seed=0, on_tick=on_tick)
    finally:
        planner.stop()
        thread.join(2)
        node.close()
        for sess in opened:
            sess.close()
    assert node.plans.received >= 3 and not node.telemetry.alive
    stop = res.events[-1]
    assert res.aborted and stop.kind is SafetyEventKind.PLAN_TIMEOUT
    assert stop.stamp - killed["t"] <= 0.4 + 0.2 + 2 * DT  # the timeout after the last plan (<= 1 plan period)
    assert cell.robots["chisel_arm"].stops >= 1


def test_tick_layout_round_trip() -> None:
    from dpaftg_ctrl.bus.bridge import TickLayout
    from dpaftg_ctrl.runtime.plan_buffer import PlanSlot

    layout = TickLayout((("chisel_arm", 7), ("gripper_arm", 7)), ("chisel_ft",), ("gripper",))
    obs = _fake_obs(0.25)
    slot = PlanSlot(Plan(0.2, None, {"skill": 3}), 5, 0.21, 0.01)
    info = TickInfo(15, 0.25, obs, None, {"chisel_arm": np.arange(7.0), "gripper_arm": -np.arange(7.0)}, slot,
                    stopped=False, filter_active=True, costs={"control": 4e-4})
    out, holding = layout.unpack(layout.pack(info, holding=True))
    assert holding and out.index == 15 and out.t == 0.25 and out.filter_active and not out.stopped
    assert out.plan.skill == 3 and out.plan.version == 5 and out.plan.age(0.25) == pytest.approx(0.05)
    np.testing.assert_array_equal(out.command["gripper_arm"], -np.arange(7.0))
    assert out.obs.grippers["gripper"].width == 0.08 and out.costs["control"] == 4e-4


def test_bridge_carries_large_plans_and_refuses_oversized_ones() -> None:
    _cfg, endpoint, opened, planner_session = _open_pair()
    cell, node = control_node(("bridge", endpoint))
    pub = planner_session().declare_publisher(Keys("dpaftg", "mem_cell").plan)
    base = time.time_ns() // 1000

    def on_tick(info):
        if info.index == 5:  # 40,000 doubles (320 kB): within the codec's limit, must arrive whole
            pub.put(PlanMsg(base + 1, info.t, np.full(40_000, 0.1)).encode())
        if info.index == 30:  # beyond MAX_PLAN_VALUES: refused with a reason, not lost silently
            raw = PlanMsg(base + 2, info.t, np.zeros(2)).encode()
            pub.put(raw + bytes(600_000))
        return False

    try:
        with cell:
            node.runner.run(1.2, seed=0, on_tick=on_tick)
    finally:
        node.close()
        for sess in opened:
            sess.close()
    assert node.plans.received >= 1 and node.plans.shape == (40_000,)
    assert node.plans.refused >= 1
