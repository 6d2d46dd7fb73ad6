"""The emulator's per-message accounting: every monitoring message gets exactly one outcome, and misses that are
artefacts (client not up yet, client gone, window still open at stop, not due under a receive multiplier)
are kept apart from real misses and late replies."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

from dpaftg_ctrl.drivers.fri.emulator import _DROPPED, _SENT, OUTCOMES, EmulatorLog, FriControllerEmulator
from dpaftg_ctrl.drivers.fri.fastpath import CommandEncoder
from dpaftg_ctrl.drivers.fri.framing import unpack_datagram
from dpaftg_ctrl.drivers.fri.messages import SessionState, decode_monitoring

P = 0.005
A = SessionState.COMMANDING_ACTIVE


def synthetic(rows, *, rm=1, t_stop=None) -> EmulatorLog:
    """rows: (state, dropped, latency or None); message i leaves at t = i * P; the anchors are what the live
    emulator records: the first reply, and any reply off the phase."""
    log = EmulatorLog(period_s=P, receive_multiplier=rm, t_stop=t_stop)
    k = 0
    for i, (state, dropped, latency) in enumerate(rows):
        log.t_tx.append(i * P)
        log.send_lateness.append(0.0)
        log.state.append(int(state))
        log.flags.append(_DROPPED if dropped else _SENT)
        delivered = not dropped and state != SessionState.IDLE
        log.k.append(k if delivered else -1)
        log.t_rx.append(math.nan if latency is None else i * P + latency)
        if latency is not None and delivered:
            anchor = log.anchors[-1][1] if log.anchors else None
            if anchor is None or (k - anchor) % rm:
                log.anchors.append((i, k))
        k += delivered
    return log


def outcomes(log: EmulatorLog) -> list[str]:
    return log.records()["outcome"].tolist()


def test_every_message_gets_exactly_one_outcome_and_artefacts_are_apart():
    idle = (SessionState.IDLE, False, None)
    ok, late, none = (A, False, 0.001), (A, False, 0.012), (A, False, None)
    rows = [idle, idle, none, none, ok, ok, none, late, (A, True, None), ok, none, none]
    log = synthetic(rows, t_stop=11 * P + 0.002)  # the last message's window is still open at stop
    assert outcomes(log) == ["idle", "idle", "before_client", "before_client", "in_time", "in_time", "missed",
                             "late", "dropped_out", "in_time", "after_client", "unjudged_at_stop"]
    s = log.summary()
    assert sum(s[name] for name in OUTCOMES) == len(rows)
    assert (s["missed_replies"], s["late_replies"], s["due"]) == (1, 1, 5)
    assert s["missed_seqs"] == [6] and s["late_seqs"] == [7]
    assert s["latency_max_s"] == pytest.approx(0.012)


def test_receive_multiplier_only_the_answered_phase_is_due():
    ok, none = (A, False, 0.001), (A, False, None)
    # rm = 3: the client answers every third delivered message from its first reply on (index 1)
    rows = [none, ok, none, none, ok, none, none, none, none, none, ok, none]
    got = outcomes(synthetic(rows, rm=3))
    assert got == ["before_client", "in_time", "not_due", "not_due", "in_time", "not_due", "not_due", "missed",
                   "not_due", "not_due", "in_time", "not_due"]


def test_not_due_messages_after_the_client_stopped_are_after_client():
    """rm = 3, the client answers 0 and 3 and is gone: the due 6 and 9 are after_client, and so are the
    not-due messages after 6 (counting them not_due made that count grow with how long the emulator ran on);
    4 and 5, before any due message went unanswered, stay not_due."""
    ok, none = (A, False, 0.001), (A, False, None)
    rows = [ok, none, none, ok, none, none, none, none, none, none, none, none]
    got = outcomes(synthetic(rows, rm=3))
    assert got == ["in_time", "not_due", "not_due", "in_time", "not_due", "not_due", "after_client",
                   "after_client", "after_client", "after_client", "after_client", "after_client"]


def test_a_phase_shift_of_the_client_is_followed():
    ok, none = (A, False, 0.001), (A, False, None)
    rows = [ok, none, ok, none, none, ok, none]  # rm = 2; after index 2 the client shifts by one
    got = outcomes(synthetic(rows, rm=2))
    assert got == ["in_time", "not_due", "in_time", "not_due", "missed", "in_time", "not_due"]


class ScriptedClient:
    """Answers the emulator like an FRI client, except: silent before ``start``, no reply to ``skip``,
    a reply ``late_by`` seconds late to ``late``, silent from ``stop`` on."""

    def __init__(self, start: int, skip: set[int], late: set[int], stop: int, late_by: float) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.start, self.skip, self.late, self.stop_at, self.late_by = start, skip, late, stop, late_by
        self.encoder = CommandEncoder("1", 7)
        self.counter = 0
        self.running = True
        self.thread = threading.Thread(target=self.run, daemon=True)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def run(self) -> None:
        while self.running:
            try:
                data, addr = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            msg = decode_monitoring(unpack_datagram(data, "1"))
            seq = msg.header.sequence_counter
            if msg.connection_info.session_state == SessionState.IDLE or seq < self.start or seq >= self.stop_at:
                continue
            if seq in self.skip:
                continue
            if seq in self.late:
                time.sleep(self.late_by)
            self.sock.sendto(self.encoder.encode(self.counter, seq, None), addr)
            self.counter += 1


def test_loopback_accounting_separates_real_misses_from_artefacts():
    period_ms = 20.0  # long enough that an in-time reply stays in time on a loaded machine
    start, stop = 8, 40
    skip, late = {15, 22}, {30}
    client = ScriptedClient(start, skip, late, stop, late_by=2.5 * period_ms * 1e-3)
    emu = FriControllerEmulator(("127.0.0.1", client.port), send_period_ms=period_ms, stage_cycles=2)
    client.thread.start()
    with emu:
        assert emu.kernel_timestamps
        deadline = time.monotonic() + 10
        while emu.log.sent < stop + 6 and time.monotonic() < deadline:
            time.sleep(0.01)
    client.running = False
    client.thread.join()
    client.sock.close()
    rec = emu.log.records()
    out = rec["outcome"]
    s = emu.log.summary()
    assert sum(s[name] for name in OUTCOMES) == s["sent"]
    idle = rec["state"] == SessionState.IDLE
    first_due = int(np.flatnonzero(~idle)[0])
    assert set(out[:first_due]) == {"idle"}
    assert set(out[first_due:start]) <= {"before_client"}  # the client was not up: not a miss
    assert np.flatnonzero(out == "missed").tolist() == sorted(skip)  # exactly the replies it left out
    assert 30 in np.flatnonzero(out == "late").tolist()
    assert s["late"] <= len(late) + 2  # a loaded machine may add one or two, never hide the scripted one
    tail = out[stop:]
    assert set(tail) <= {"after_client", "unjudged_at_stop"} and "after_client" in set(tail)
    answered = (out == "in_time") | (out == "late")
    assert answered.sum() == stop - start - len(skip)
    assert np.all(rec["latency"][out == "in_time"] <= period_ms * 1e-3)
    assert s["unknown_reflection"] == 0 and s["duplicate_replies"] == 0 and s["sequence_errors"] == 0
