"""The FRI controller emulator's log: live counters and one record per monitoring message, and their summary
(``drivers/fri/emulator.py`` keeps it; re-exported there)."""

from __future__ import annotations

import array
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpaftg_ctrl.drivers.fri.messages import SessionState

__all__ = ["OUTCOMES", "EmulatorLog"]

# per-message flags
_DROPPED, _DELAYED, _SENT = 1, 2, 4

OUTCOMES = ("idle", "dropped_out", "before_client", "not_due", "in_time", "late", "missed", "after_client",
            "unjudged_at_stop", "unsent_at_stop")


def _percentile(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if values.size else None


@dataclass
class EmulatorLog:
    """What the controller saw: live counters plus one record per monitoring message.

    The records say, for each message: its session state, whether it was delivered, when it actually left
    (``t_tx``, wall time just before ``sendto``), how late the emulator was in sending it against its nominal
    cycle time, and when the first reply reflecting it arrived (``t_rx``, the kernel's receive stamp, so that
    the emulator's own scheduling delay in reading the socket never counts against the client). ``summary()``
    classifies every message into exactly one of :data:`OUTCOMES`:

    ``idle``: IDLE, no reply expected. ``dropped_out``: lost on purpose (packet loss). ``before_client``: sent
    before the first reply ever reflected (the client was not up yet). ``not_due``: with receive multiplier
    > 1, not the message of its window that the client answers (phase taken from the client's replies).
    ``in_time`` / ``late``: answered within / after one send period of its actual send. ``missed``: due,
    never answered, while a later message was answered (a real miss). ``after_client``: due, never answered,
    and no later message was answered either (the client stopped or died: shutdown), and every not-due message
    after the first of those. ``unjudged_at_stop``:
    its reply window had not ended when the emulator stopped. ``unsent_at_stop``: still held by a delay spike.

    The records cost ~34 bytes per message (~120 MB per hour at 1 ms): fine for benches and tests; a standalone
    emulator left running for days at 1 ms should be restarted now and then.
    """

    sent: int = 0
    dropped_out: int = 0  # monitoring messages lost on purpose (packet loss)
    delayed_out: int = 0
    replies: int = 0
    dropped_in: int = 0  # replies lost on purpose
    duplicate_replies: int = 0  # a second reply reflecting the same message
    decode_errors: int = 0
    wrong_id: int = 0
    sequence_errors: int = 0
    unknown_reflection: int = 0  # a reflected counter the emulator never sent
    phase_resyncs: int = 0  # receive multiplier > 1: the client's answering phase moved
    commands_outside_active: int = 0
    missing_commands: int = 0  # replies in COMMANDING_ACTIVE without joint positions
    velocity_violations: int = 0
    position_commands: int = 0
    overruns: int = 0  # cycles the emulator itself started late by more than a period
    caught_up: int = 0  # cycles sent late (catch_up_s) rather than skipped
    live_late: int = 0  # replies the live quality counted as not in time (nominal send + window)
    period_s: float = 0.005
    receive_multiplier: int = 1
    t_stop: float | None = None  # wall time the emulator stopped
    state_changes: list[dict[str, Any]] = field(default_factory=list)
    # per monitoring message, indexed by its sequence counter
    t_tx: array.array = field(default_factory=lambda: array.array("d"))
    send_lateness: array.array = field(default_factory=lambda: array.array("d"))
    state: array.array = field(default_factory=lambda: array.array("b"))
    flags: array.array = field(default_factory=lambda: array.array("B"))
    k: array.array = field(default_factory=lambda: array.array("q"))  # index among delivered non-IDLE, or -1
    t_rx: array.array = field(default_factory=lambda: array.array("d"))
    anchors: list[tuple[int, int]] = field(default_factory=list)  # (seq, k) of replies that set the phase

    _RECORDS = ("t_tx", "send_lateness", "state", "flags", "k", "t_rx")

    def records(self) -> dict[str, np.ndarray]:
        """The per-message records as arrays (index = sequence counter), with each message's outcome."""
        out = {name: np.frombuffer(getattr(self, name), dtype=np.dtype(getattr(self, name).typecode)).copy()
               for name in self._RECORDS}
        out["outcome"] = self._classify(out)
        out["latency"] = out["t_rx"] - out["t_tx"]
        return out

    def _classify(self, r: dict[str, np.ndarray]) -> np.ndarray:
        n = r["state"].size
        outcome = np.full(n, "", dtype=object)
        idle = r["state"] == SessionState.IDLE
        dropped = (r["flags"] & _DROPPED) != 0
        sent = (r["flags"] & _SENT) != 0
        answered = np.isfinite(r["t_rx"])
        outcome[idle] = "idle"
        outcome[~idle & dropped] = "dropped_out"
        candidate = ~idle & ~dropped
        outcome[candidate & ~sent] = "unsent_at_stop"
        candidate &= sent
        # due-ness from the client's phase: the newest anchor at or before each message
        seq = np.arange(n)
        due = np.zeros(n, dtype=bool)
        anchored = np.zeros(n, dtype=bool)
        if self.anchors:
            a_seq = np.array([a[0] for a in self.anchors])
            a_k = np.array([a[1] for a in self.anchors])
            idx = np.searchsorted(a_seq, seq, side="right") - 1
            anchored = idx >= 0
            k_anchor = np.where(anchored, a_k[np.maximum(idx, 0)], 0)
            due = anchored & ((r["k"] - k_anchor) % self.receive_multiplier == 0)
        outcome[candidate & ~anchored] = "before_client"
        outcome[candidate & anchored & ~due & ~answered] = "not_due"
        judged = candidate & anchored & (due | answered)
        latency = r["t_rx"] - r["t_tx"]
        outcome[judged & answered & (latency <= self.period_s)] = "in_time"
        outcome[judged & answered & ~(latency <= self.period_s)] = "late"
        unanswered = judged & ~answered
        last_answered = int(np.flatnonzero(answered)[-1]) if answered.any() else -1
        window_open = (np.full(n, False) if self.t_stop is None
                       else r["t_tx"] + self.period_s > self.t_stop)
        outcome[unanswered & window_open] = "unjudged_at_stop"
        unanswered &= ~window_open
        dead = unanswered & (seq > last_answered)
        outcome[dead] = "after_client"
        outcome[unanswered & (seq < last_answered)] = "missed"
        if dead.any():
            # once a due message went unanswered with the client gone, the not-due ones after it are not the
            # client's either: counting them not_due made that count grow with however long the emulator ran on
            first_dead = int(np.flatnonzero(dead)[0])
            outcome[(outcome == "not_due") & (seq > first_dead)] = "after_client"
        return outcome

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: v for k, v in self.__dict__.items()
                               if k not in self._RECORDS and k not in ("anchors", "state_changes")}
        r = self.records()
        counts = {name: int(np.count_nonzero(r["outcome"] == name)) for name in OUTCOMES}
        out.update(counts)
        out["due"] = counts["in_time"] + counts["late"] + counts["missed"]
        out["missed_replies"] = counts["missed"]
        out["late_replies"] = counts["late"]
        answered = (r["outcome"] == "in_time") | (r["outcome"] == "late")
        lat = r["latency"][answered]
        # the controller's view: from the nominal cycle time (adds the emulator's own send lateness)
        ctrl = lat + r["send_lateness"][answered]
        lateness = r["send_lateness"][(r["flags"] & _SENT) != 0]
        out.update(latency_p50_s=_percentile(lat, 50), latency_p99_s=_percentile(lat, 99),
                   latency_max_s=float(lat.max()) if lat.size else None,
                   controller_latency_p99_s=_percentile(ctrl, 99),
                   send_lateness_p99_s=_percentile(lateness, 99),
                   send_lateness_max_s=float(lateness.max()) if lateness.size else None,
                   state_changes=list(self.state_changes))
        missed = np.flatnonzero(r["outcome"] == "missed")
        out["missed_seqs"] = missed[:50].tolist()  # the first ones, to look at
        out["late_seqs"] = np.flatnonzero(r["outcome"] == "late")[:50].tolist()
        return out
