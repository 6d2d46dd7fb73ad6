"""The shared-memory channel between KukaFriRobot and its reply loop: seqlocks, counters, rings, event ring."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.drivers.fri import channel as ch_mod
from dpaftg_ctrl.drivers.fri.channel import COUNTERS, EVENT_SLOT_BYTES, EVENT_SLOTS, RING, SAMPLE_RING, Channel


@pytest.fixture(params=[True, False], ids=["memfd", "anonymous"])
def ch(request):
    c = Channel(7, shared=request.param)
    yield c
    c.close()


def test_a_command_is_seen_once_and_never_half_written(ch):
    assert ch.poll_command() is None  # nothing written yet
    ch.write_command(ch_mod.MODE_VELOCITY, 1.5, np.arange(7.0))
    mode, stamp, target = ch.poll_command()
    assert (mode, stamp) == (ch_mod.MODE_VELOCITY, 1.5) and np.array_equal(target, np.arange(7.0))
    assert ch.poll_command() is None  # unchanged since the last poll
    # a writer caught mid-write (odd version): the reader keeps its previous command instead of waiting
    ch.u[ch_mod._U_CMD_VER] += 1
    ch.cmd[2:] = -1.0
    assert ch.poll_command() is None
    ch.u[ch_mod._U_CMD_VER] += 1
    assert np.array_equal(ch.poll_command()[2], np.full(7, -1.0))
    ch.write_command(ch_mod.MODE_STOP, 2.0, None)
    mode, _, target = ch.poll_command()
    assert mode == ch_mod.MODE_STOP and np.array_equal(target, np.full(7, -1.0))


def test_state_reads_are_consistent_or_refused(ch):
    version, block = ch.read_state()
    assert np.all(np.isnan(block))  # "nothing yet" after reset
    ch.begin_state()
    ch.state[:] = 3.0
    assert ch.read_state() is None  # stuck mid-write: the reader gives up instead of spinning forever
    ch.end_state()
    v2, block = ch.read_state()
    assert v2 == version + 2 and np.all(block == 3.0)


def test_counters_are_named_and_start_at_zero(ch):
    assert ch.counter_snapshot() == dict.fromkeys(COUNTERS, 0)
    ch.inc("late_replies")
    ch.inc("decode_errors", 5)
    snap = ch.counter_snapshot(("late_replies", "decode_errors"))
    assert snap == {"late_replies": 1, "decode_errors": 5}
    with pytest.raises(KeyError):
        ch.inc("no_such_counter")


def test_reply_rings_keep_the_newest_in_order(ch):
    for i in range(10):
        ch.record_reply(i * 1e-6, i * 2e-6)
    p, t = ch.ring_values()
    assert np.allclose(p, np.arange(10) * 1e-6) and np.allclose(t, np.arange(10) * 2e-6)
    for i in range(10, RING + 5):
        ch.record_reply(i * 1e-6, 0.0)
    p, _ = ch.ring_values()
    assert p.size == RING and p[0] == pytest.approx(5e-6) and p[-1] == pytest.approx((RING + 4) * 1e-6)


def _push(ch, i):
    ch.push_sample(float(i), 1e6 + i * 0.005, np.full(7, i), np.full(7, -i), None if i % 2 else np.full(7, 2.0 * i))


def test_the_sample_ring_hands_over_every_joint_state_once(ch):
    assert ch.sample_count == 0
    rows, lost, nxt = ch.read_samples(0)
    assert rows.shape == (0, 3 + 3 * 7) and lost == 0 and nxt == 0
    for i in range(5):
        _push(ch, i)
    rows, lost, nxt = ch.read_samples(0)
    assert lost == 0 and nxt == 5 and rows[:, ch_mod.SA_RX].tolist() == [0, 1, 2, 3, 4]
    assert np.all(rows[:, 3:10] == np.arange(5)[:, None]) and np.all(rows[:, 10:17] == -np.arange(5)[:, None])
    assert rows[:, ch_mod.SA_HAS_TAU].tolist() == [1, 0, 1, 0, 1] and np.all(rows[4, 17:] == 8.0)
    assert ch.read_samples(nxt)[0].size == 0  # nothing new: nothing twice
    for i in range(5, 8):
        _push(ch, i)
    rows, lost, nxt = ch.read_samples(nxt)
    assert rows[:, 0].tolist() == [5, 6, 7] and lost == 0 and nxt == 8


def test_a_reader_a_ring_behind_counts_what_was_overwritten(ch):
    for i in range(SAMPLE_RING + 100):
        _push(ch, i)
    rows, lost, nxt = ch.read_samples(0)
    # the oldest kept is the newest RING - 1 (the writer may be filling slot n - RING): the rest are lost, counted
    assert len(rows) == SAMPLE_RING - 1 and lost == 101 and nxt == SAMPLE_RING + 100
    assert rows[0, 0] == 101 and rows[-1, 0] == SAMPLE_RING + 99
    assert np.all(np.diff(rows[:, 0]) == 1)
    for i in range(SAMPLE_RING + 100, SAMPLE_RING + 110):
        _push(ch, i)
    rows, lost, nxt = ch.read_samples(nxt, limit=4)  # a capture queue of 4: the newest 4, 6 counted lost
    assert rows[:, 0].tolist() == list(range(SAMPLE_RING + 106, SAMPLE_RING + 110)) and lost == 6


def test_event_ring_overflow_is_counted_and_long_events_are_cut(ch):
    for i in range(EVENT_SLOTS + 44):
        ch.push_event({"t": float(i), "kind": "device_fault", "severity": "INFO", "source": "arm",
                       "message": f"event {i}", "data": {"i": i}})
    got = ch.pop_events()
    assert len(got) == EVENT_SLOTS and got[0]["data"]["i"] == 44 and got[-1]["message"] == f"event {EVENT_SLOTS + 43}"
    assert ch.events_lost_read == 44
    assert ch.pop_events() == []
    ch.push_event({"t": 0.0, "kind": "device_fault", "severity": "STOP", "source": "arm", "message": "x" * 5000,
                   "data": {"big": "y" * 5000}})
    (cut,) = ch.pop_events()
    assert cut["severity"] == "STOP" and 0 < len(cut["message"]) < EVENT_SLOT_BYTES


def test_the_reply_side_maps_the_same_memory():
    ch = Channel(7, shared=True)
    import os

    other = Channel(7, shared=True, fd=os.dup(ch.fileno()))  # what the reply process does with its inherited fd
    try:
        other.inc("received", 3)
        other.begin_state()
        other.state[:] = 1.0
        other.end_state()
        assert ch.counter("received") == 3 and np.all(ch.read_state()[1] == 1.0)
        ch.write_command(ch_mod.MODE_VELOCITY, 4.0, np.ones(7))
        assert other.poll_command()[1] == 4.0
    finally:
        other.close()
        ch.close()
    with pytest.raises(RuntimeError, match="not shared"):
        Channel(7, shared=False).fileno()
