"""The control node's plan intake (RemotePlans.accept) without a bus: sequence epochs and honest refusals."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.bus.codec import PlanMsg, SequenceCheck
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.bus.nodes import MAX_PLAN_SEQUENCE_JUMP, RemotePlans
from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.runtime.plan_buffer import PlanBuffer

TOP = 2**64 - 1


@pytest.fixture
def plans() -> RemotePlans:
    reasons: list[str] = []
    p = RemotePlans(None, Keys("dpaftg", "cell"), PlanBuffer(), SimClock(10.0), plan_timeout=0.5,
                    on_estop=lambda why: None, on_refused=reasons.append)
    p.reasons = reasons  # type: ignore[attr-defined]
    return p


def plan(seq: int, stamp: float, epoch: int) -> bytes:
    return PlanMsg(seq, stamp, np.array([0.1, 0.2]), skill=1, epoch=epoch).encode()


def test_a_plan_numbered_2_64_minus_1_locks_out_no_later_plan(plans) -> None:
    a, b = 0x1111, 0x2222
    assert plans.accept(plan(5, 9.90, a), 0)
    assert not plans.accept(plan(TOP, 9.91, a), 0)  # a foreign number inside session a: refused, not kept
    assert plans.accept(plan(6, 9.92, a), 0)  # so session a goes on
    assert plans.accept(plan(TOP, 9.93, b), 0)  # the first plan of a session may have any number
    assert not plans.accept(plan(TOP, 9.94, b), 0)  # (a repeat is still a repeat)
    assert plans.accept(plan(1, 9.95, 0x3333), 0)  # and a later session starts afresh from 1
    assert plans.accept(plan(2, 9.96, 0x3333), 0)
    assert plans.received == 5 and plans.refused == 2 and plans.seq.new_epochs == 2
    assert plans.buffer.latest().obs_t == pytest.approx(9.96)


def test_accept_reports_a_plan_the_buffer_refuses_as_refused(plans) -> None:
    assert plans.accept(plan(1, 9.95, 7), 0)
    version = plans.buffer.version
    assert not plans.accept(plan(2, 9.90, 7), 0)  # a newer number, but an older observation than the current
    assert plans.buffer.version == version and plans.buffer.latest().obs_t == pytest.approx(9.95)
    assert plans.received == 1 and plans.refused == 1
    assert "older than the current plan" in plans.reasons[-1]


def test_sequence_check_within_an_epoch() -> None:
    seq = SequenceCheck(max_jump=10)
    assert seq.accept("p", 100, epoch=1) and seq.accept("p", 105, epoch=1) and seq.gaps == 4
    assert not seq.accept("p", 105, epoch=1) and not seq.accept("p", 116, epoch=1)
    assert seq.accept("p", 3, epoch=2) and seq.accept("p", 4, epoch=2) and seq.new_epochs == 1
    assert seq.refused == 2
    assert MAX_PLAN_SEQUENCE_JUMP >= 1 << 16
