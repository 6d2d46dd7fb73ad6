"""FRI session logic without sockets: replies per state, counters, re-seeding, integrator limits, watchdog."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from dpaftg_ctrl.drivers.fri.messages import (
    COMMAND_MESSAGE_ID,
    MONITORING_MESSAGE_ID,
    ConnectionInfo,
    ConnectionQuality,
    DecodeError,
    IpoData,
    MessageHeader,
    MonitorData,
    MonitoringMessage,
    SessionState,
)
from dpaftg_ctrl.drivers.fri.session import CommandIntegrator, FriSession, IntegratorLimits, WrongMessageId
from dpaftg_ctrl.types import SafetyEventKind, Severity

QD_MAX = np.array([1.7, 1.7, 1.7, 2.2, 2.4, 3.1, 3.1])
DT = 0.005


def limits(qdd=10.0, stop=5.0) -> IntegratorLimits:
    return IntegratorLimits(np.full(7, -2.9), np.full(7, 2.9), QD_MAX, qdd, stop)


def monitoring(seq, state, q=None, ipo=None, *, quality=ConnectionQuality.EXCELLENT, multiplier=1, msg_id=None):
    q = np.zeros(7) if q is None else q
    return MonitoringMessage(
        header=MessageHeader(MONITORING_MESSAGE_ID if msg_id is None else msg_id, seq, 0),
        monitor_data=MonitorData(measured_joint_position=tuple(q)),
        connection_info=ConnectionInfo(state, quality, 5, multiplier),
        ipo_data=None if ipo is None else IpoData(joint_position=tuple(ipo)))


@pytest.fixture
def session():
    events = []
    s = FriSession(CommandIntegrator(limits(), watchdog_timeout_s=2 / 60), 7, DT, "arm", on_event=events.append)
    s.events = events
    return s


def test_no_reply_in_idle_and_counters_in_other_states(session):
    assert session.handle(monitoring(10, SessionState.IDLE), 0.0) is None
    replies = [session.handle(monitoring(11 + i, SessionState.MONITORING_WAIT), 0.0) for i in range(3)]
    assert [r.header.sequence_counter for r in replies] == [0, 1, 2]  # the client's own counter, from 0
    assert [r.header.reflected_sequence_counter for r in replies] == [11, 12, 13]
    assert all(r.header.message_identifier == COMMAND_MESSAGE_ID for r in replies)
    assert all(r.command_data is None for r in replies)  # nothing commanded outside the command states


def test_receive_multiplier_answers_every_nth_message(session):
    replies = [session.handle(monitoring(i, SessionState.MONITORING_READY, multiplier=3), 0.0) for i in range(9)]
    sent = [r for r in replies if r is not None]
    assert [r.header.reflected_sequence_counter for r in sent] == [2, 5, 8]


def test_wrong_message_identifier_is_refused(session):
    with pytest.raises(WrongMessageId):
        session.handle(monitoring(0, SessionState.MONITORING_WAIT, msg_id=COMMAND_MESSAGE_ID), 0.0)


def test_positions_only_in_commanding_active_and_reseeded_from_ipo(session):
    q = np.full(7, 0.1)
    ipo = np.full(7, 0.2)
    wait = session.handle(monitoring(0, SessionState.COMMANDING_WAIT, q, ipo), 0.0)
    assert wait.command_data.joint_position == tuple(ipo)  # the SDK's echo of the ipo position: a hold
    session.integrator.set_velocity(np.full(7, 1.0), 0.0)  # stale on the next state change: re-issued below
    active = session.handle(monitoring(1, SessionState.COMMANDING_ACTIVE, q, ipo), 0.001)
    assert np.allclose(active.command_data.joint_position, ipo)  # re-seeded, no jump from the old command
    session.integrator.set_velocity(np.full(7, 1.0), 0.001)
    nxt = session.handle(monitoring(2, SessionState.COMMANDING_ACTIVE, q, ipo), 0.002)
    step = np.asarray(nxt.command_data.joint_position) - ipo
    assert np.allclose(step, 10.0 * DT * DT)  # acceleration-limited: v = a dt, q += v dt
    out = session.handle(monitoring(3, SessionState.MONITORING_READY, q), 0.003)
    assert out.command_data is None
    stop = [e for e in session.events if e.severity == Severity.STOP]
    assert stop and "left COMMANDING_ACTIVE" in stop[0].message
    assert np.allclose(session.integrator.position, q)  # re-seeded from the measured position


def test_poor_quality_holds_and_raises_an_event(session):
    session.handle(monitoring(0, SessionState.COMMANDING_ACTIVE), 0.0)
    session.integrator.set_velocity(QD_MAX * 0.5, 0.0)
    for i in range(100):
        session.handle(monitoring(1 + i, SessionState.COMMANDING_ACTIVE), 0.0)
    assert np.allclose(session.integrator.velocity, QD_MAX * 0.5)
    for i in range(100):
        session.handle(monitoring(200 + i, SessionState.COMMANDING_ACTIVE, quality=ConnectionQuality.POOR), 0.0)
    assert np.allclose(session.integrator.velocity, 0.0)  # ramped down at the stop deceleration
    assert any("quality POOR" in e.message and e.kind == SafetyEventKind.DEVICE_FAULT for e in session.events)


def test_integrator_limits_velocity_acceleration_and_position():
    integ = CommandIntegrator(limits(qdd=10.0), watchdog_timeout_s=1.0)
    integ.reseed(np.zeros(7))
    integ.set_velocity(QD_MAX * 10, 0.0)  # beyond the limits: clipped
    prev_q, prev_v = integ.position, integ.velocity
    for _ in range(2000):
        q = integ.step(DT, 0.0)
        v = (q - prev_q) / DT
        assert np.all(np.abs(v) <= QD_MAX + 1e-9)
        assert np.all(np.abs(v - prev_v) <= 10.0 * DT + 1e-9)
        assert np.all(q <= 2.9 + 1e-12)
        prev_q, prev_v = q, v
    assert np.allclose(q, 2.9)  # held at the position limit, not beyond


def test_watchdog_ramps_to_zero_when_the_command_is_stale(session):
    integ = session.integrator
    session.handle(monitoring(0, SessionState.COMMANDING_ACTIVE), 0.0)
    integ.set_velocity(np.full(7, 0.5), 0.0)
    t = 0.0
    for i in range(100):  # fresh enough: the newest command is younger than two control periods
        t = i * DT * 0.05
        session.handle(monitoring(1 + i, SessionState.COMMANDING_ACTIVE), t)
    assert np.allclose(integ.velocity, 0.5)
    speeds = []
    for i in range(60):
        t = 1.0 + i * DT
        session.handle(monitoring(200 + i, SessionState.COMMANDING_ACTIVE), t)
        speeds.append(integ.velocity[0])
    assert speeds[-1] == 0.0
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(speeds))  # monotone ramp
    assert speeds[0] == pytest.approx(0.5 - 5.0 * DT)  # at the configured stop deceleration
    assert sum(e.kind == SafetyEventKind.OVERRUN for e in session.events) == 1


def test_stop_ramps_and_a_new_command_resumes():
    integ = CommandIntegrator(limits(), watchdog_timeout_s=10.0)
    integ.reseed(np.zeros(7))
    integ.set_velocity(np.full(7, 1.0), 0.0)
    for _ in range(100):
        integ.step(DT, 0.0)
    integ.stop()
    for _ in range(100):
        integ.step(DT, 0.0)
    assert np.allclose(integ.velocity, 0.0)
    integ.set_velocity(np.full(7, 1.0), 0.0)
    integ.step(DT, 0.0)
    assert np.all(integ.velocity > 0)


def test_a_reply_period_beyond_100_ms_is_refused_and_leaves_the_session_as_it_was(session):
    """Found by ``dpaftg fuzz fri``: send period x receive multiplier is the integrator's step at once."""
    q = np.full(7, 0.1)
    session.handle(monitoring(1, SessionState.COMMANDING_WAIT, q, ipo=q), 0.0)
    session.handle(monitoring(2, SessionState.COMMANDING_ACTIVE, q, ipo=q), DT)
    state, counter = session.state, session.sequence_counter
    with pytest.raises(DecodeError, match="reply period"):
        session.handle(monitoring(3, SessionState.MONITORING_READY, q, multiplier=21), 2 * DT)  # 5 ms x 21
    assert session.state == state and session.sequence_counter == counter
    assert session.handle(monitoring(4, SessionState.COMMANDING_ACTIVE, q, multiplier=20), 3 * DT) is None
