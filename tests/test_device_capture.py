"""The device contract's capture queue (dpaftg_ctrl.devices.SampleQueue): every sample once, overflow counted.

Every driver's use of it is checked by the conformance suite (tests/conformance: drain, overflow, stop).
"""

from __future__ import annotations

import threading

import pytest

from dpaftg_ctrl.devices import SampleQueue


def test_sample_queue_keeps_every_sample_while_open_and_counts_what_a_full_one_drops():
    q = SampleQueue(4)
    q.put(0)
    assert q.drain() == [] and not q.active  # closed: nothing kept, nothing counted
    q.open()
    for i in range(3):
        q.put(i)
    assert q.drain() == [0, 1, 2] and q.drain() == [] and q.overflowed == 0
    for i in range(10):
        q.put(i)
    assert q.drain() == [6, 7, 8, 9] and q.overflowed == 6  # the oldest go, counted
    q.lost(2)
    assert q.overflowed == 8
    q.open(capacity=2)  # a fresh capture: what was kept is dropped, the count stays
    for i in range(3):
        q.put(i)
    assert q.drain() == [1, 2] and q.overflowed == 9 and q.capacity == 2
    q.open()
    assert q.capacity == 4
    q.close()
    q.put(1)
    assert q.drain() == [] and not q.active
    with pytest.raises(ValueError):
        SampleQueue(0)
    with pytest.raises(ValueError):
        q.open(capacity=1.5)
    # a writer thread and a drainer: every sample exactly once, in order
    q = SampleQueue(100_000)
    q.open()
    n = 50_000
    writer = threading.Thread(target=lambda: [q.put(i) for i in range(n)])
    got: list[int] = []
    writer.start()
    while writer.is_alive():
        got += q.drain()
    writer.join()
    got += q.drain()
    assert got == list(range(n)) and q.overflowed == 0
