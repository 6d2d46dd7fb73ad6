"""The shared memory between ``KukaFriRobot`` (control process) and its reply loop (own process or thread).

One flat buffer (a Linux ``memfd`` when the loop runs in its own process, an anonymous map otherwise), viewed as
numpy arrays at fixed offsets: no pickling, no queue, no lock on the fast path. Each side writes only its own
regions:

* ``command`` (control side): joint-velocity target, its stamp (``time.perf_counter``, CLOCK_MONOTONIC, the
  same clock in both processes) and a mode (velocity / stop). A seqlock over it: the writer makes the version
  odd, writes, makes it even; the reply loop reads it only when the version moved, and if it catches a write
  in progress it keeps the previous command for this datagram instead of waiting (it never blocks on the
  control process).
* ``state`` (reply side): the newest measured state and the session's health, under a second seqlock; readers
  retry on a torn read.
* counters (reply side, one writer each): the driver's error counters and reply statistics.
* two rings of float64 (reply side): per reply, the decode-to-send time and the kernel-receive-to-send time.
* the sample ring (reply side): every measured joint state, one slot per monitoring message (receive time,
  controller time, q, qd, tau), so that a recorder gets each of them (``KukaFriRobot.drain``), not just the
  newest. The writer fills a slot, then bumps the count; the reader copies the slots it has not seen and
  counts those the writer may have overwritten meanwhile as lost (a reader more than a ring behind).
* an event ring (reply side): JSON-encoded safety events in fixed slots (rare: state changes, quality, watchdog).

The seqlocks rely on x86-64's store and load ordering (stores are not reordered with stores, loads not with
loads), and each numpy access being a separate C call (a compiler barrier). On a weakly ordered CPU the
versions would need fences.
"""

from __future__ import annotations

import contextlib
import json
import math
import mmap
import os
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["COUNTERS", "ERROR_COUNTERS", "STAT_COUNTERS", "Channel", "Layout"]

ERROR_COUNTERS = ("framing_errors", "decode_errors", "wrong_id", "foreign_sender", "send_errors",
                  "socket_errors", "internal_errors", "connection_lost")
# reply statistics (health detail): ``late_replies``: kernel receive -> reply sent took longer than one send
# period; ``sequence_gaps``: monitoring messages missing from the controller's counter (lost before us);
# ``discarded_at_start``: datagrams queued before the loop ran, dropped unanswered (all would be late)
STAT_COUNTERS = ("received", "replies_sent", "position_commands_sent", "late_replies", "sequence_gaps",
                 "discarded_at_start", "events_lost")
COUNTERS = ERROR_COUNTERS + STAT_COUNTERS

# uint64 slots
_U_CMD_VER, _U_STATE_VER, _U_EVENTS, _U_RING, _U_READY, _U_STOP, _U_SCHED, _U_PID, _U_SAMPLES = range(9)
_U_COUNTERS = 9
# control words
READY_NOT_YET, READY_RUNNING, READY_EXITED = 0, 1, 2
MODE_NONE, MODE_VELOCITY, MODE_STOP = 0, 1, 2
# state block scalars
(ST_RX, ST_DEVICE_TIME, ST_HAS_TAU, ST_SESSION, ST_QUALITY, ST_TRACKING, ST_LOST, ST_WATCHDOG, ST_HOLD,
 ST_JOINTS) = range(10)
# scheduling result bits
SCHED_FIFO_OK, SCHED_FIFO_DENIED, AFFINITY_OK, AFFINITY_DENIED, GC_FROZEN = 1, 2, 4, 8, 16

EVENT_SLOTS = 256
EVENT_SLOT_BYTES = 1024
RING = 1 << 17  # 131072 replies: 131 s at 1 ms
SAMPLE_RING = 1 << 13  # 8192 joint states: 8 s at 1 ms, 41 s at 5 ms
# a sample slot: [rx_time, device_time, has_tau, q, qd, tau]
SA_RX, SA_DEVICE_TIME, SA_HAS_TAU = range(3)
_EVENT_LEN = struct.Struct("<I")
_SEQLOCK_TRIES = 2_000  # a state write takes ~20 us; past this the reader keeps its cached sample


@dataclass(frozen=True)
class Layout:
    """Offsets (in elements) of every region for ``dof`` joints."""

    dof: int

    # float64 regions, in order
    @property
    def cmd(self) -> tuple[int, int]:  # [mode, stamp, target x dof]
        return 0, 2 + self.dof

    # state: [rx_time, device_time, has_tau, session_state, quality, tracking, lost, watchdog, holding,
    #         joint_count, q, qd, tau, q_cmd, qd_cmd] (NaN: none)
    STATE_SCALARS = 10

    @property
    def slices(self) -> dict[str, slice]:
        """The joint vectors within the state block."""
        d, b = self.dof, self.STATE_SCALARS
        return {name: slice(b + i * d, b + (i + 1) * d) for i, name in enumerate(("q", "qd", "tau", "q_cmd",
                                                                                   "qd_cmd"))}

    @property
    def state(self) -> tuple[int, int]:
        start = self.cmd[1]
        return start, start + self.STATE_SCALARS + 5 * self.dof

    @property
    def rings(self) -> tuple[int, int]:
        start = self.state[1]
        return start, start + 2 * RING

    @property
    def sample_width(self) -> int:
        return 3 + 3 * self.dof

    @property
    def sample_ring(self) -> tuple[int, int]:
        start = self.rings[1]
        return start, start + SAMPLE_RING * self.sample_width

    @property
    def n_float(self) -> int:
        return self.sample_ring[1]

    @property
    def n_u64(self) -> int:
        return _U_COUNTERS + len(COUNTERS)

    @property
    def size(self) -> int:
        return 8 * (self.n_u64 + self.n_float) + EVENT_SLOTS * EVENT_SLOT_BYTES


class Channel:
    def __init__(self, dof: int, *, shared: bool, fd: int | None = None) -> None:
        self.layout = lay = Layout(dof)
        self.dof = dof
        self._fd: int | None = None
        if fd is not None:  # the reply process maps the memfd it inherited
            self._fd = fd
            self._map = mmap.mmap(fd, lay.size)
        elif shared:
            name = "dpaftg-fri"
            self._fd = os.memfd_create(name) if hasattr(os, "memfd_create") else _tempfile_fd()
            os.ftruncate(self._fd, lay.size)
            self._map = mmap.mmap(self._fd, lay.size)
        else:
            self._map = mmap.mmap(-1, lay.size)
        buf = memoryview(self._map)
        n_u = lay.n_u64
        self.u = np.frombuffer(buf, dtype=np.uint64, count=n_u)
        self.f = np.frombuffer(buf, dtype=np.float64, count=lay.n_float, offset=8 * n_u)
        ev_off = 8 * (n_u + lay.n_float)
        self.events = np.frombuffer(buf, dtype=np.uint8, count=EVENT_SLOTS * EVENT_SLOT_BYTES, offset=ev_off)
        c0, c1 = lay.cmd
        self.cmd = self.f[c0:c1]
        s0, s1 = lay.state
        self.state = self.f[s0:s1]
        r0, _ = lay.rings
        self.processing_ring = self.f[r0:r0 + RING]
        self.turnaround_ring = self.f[r0 + RING:r0 + 2 * RING]
        q0, q1 = lay.sample_ring
        self.sample_slots = self.f[q0:q1].reshape(SAMPLE_RING, lay.sample_width)
        self.counters = self.u[_U_COUNTERS:_U_COUNTERS + len(COUNTERS)]
        self._counter_index = {name: i for i, name in enumerate(COUNTERS)}
        self._events_read = 0
        self._cmd_seen = 0
        self.events_lost_read = 0  # control side: events overwritten before they were read
        if fd is None:
            self.reset()

    # -- lifecycle ------------------------------------------------------------------------------------
    def fileno(self) -> int:
        """The shared buffer's file descriptor (for the reply process to inherit)."""
        if self._fd is None:
            raise RuntimeError("this channel is not shared (thread mode)")
        return self._fd

    def reset(self) -> None:
        """Zero everything (before a reply loop starts); the state reads as 'nothing yet'."""
        self.u[:] = 0
        self.f[:] = 0.0
        self.state[:] = math.nan
        self._events_read = 0
        self._cmd_seen = 0

    def close(self) -> None:
        for name in ("u", "f", "events", "cmd", "state", "processing_ring", "turnaround_ring", "sample_slots",
                     "counters"):
            self.__dict__.pop(name, None)
        with contextlib.suppress(BufferError):  # a view still held somewhere: the map goes with the last one
            self._map.close()
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    # -- control words --------------------------------------------------------------------------------
    @property
    def ready(self) -> int:
        return int(self.u[_U_READY])

    @ready.setter
    def ready(self, value: int) -> None:
        self.u[_U_READY] = value

    @property
    def stop_requested(self) -> bool:
        return bool(self.u[_U_STOP])

    def request_stop(self) -> None:
        self.u[_U_STOP] = 1

    @property
    def sched(self) -> int:
        return int(self.u[_U_SCHED])

    @sched.setter
    def sched(self, bits: int) -> None:
        self.u[_U_SCHED] = bits

    @property
    def pid(self) -> int:
        return int(self.u[_U_PID])

    @pid.setter
    def pid(self, value: int) -> None:
        self.u[_U_PID] = value

    # -- counters (reply side writes) -----------------------------------------------------------------
    def inc(self, name: str, n: int = 1) -> None:
        self.counters[self._counter_index[name]] += n

    def counter(self, name: str) -> int:
        return int(self.counters[self._counter_index[name]])

    def counter_snapshot(self, names: tuple[str, ...] = COUNTERS) -> dict[str, int]:
        values = self.counters.tolist()
        return {n: int(values[self._counter_index[n]]) for n in names}

    # -- command (control side writes, reply side reads) ----------------------------------------------
    def write_command(self, mode: int, stamp: float, target: np.ndarray | None) -> None:
        """Seqlock write; the caller serialises writers (one lock in the control process)."""
        u, cmd = self.u, self.cmd
        u[_U_CMD_VER] += 1  # odd: write in progress
        cmd[0] = mode
        cmd[1] = stamp
        if target is not None:
            cmd[2:] = target
        u[_U_CMD_VER] += 1

    def poll_command(self) -> tuple[int, float, np.ndarray] | None:
        """The command if it changed since the last poll and is not being written right now, else None."""
        v1 = int(self.u[_U_CMD_VER])
        if v1 == self._cmd_seen or v1 & 1:
            return None
        mode, stamp = float(self.cmd[0]), float(self.cmd[1])
        target = self.cmd[2:].copy()
        if int(self.u[_U_CMD_VER]) != v1:
            return None  # torn: try again at the next datagram
        self._cmd_seen = v1
        return int(mode), stamp, target

    # -- state (reply side writes, control side reads) ------------------------------------------------
    def begin_state(self) -> None:
        self.u[_U_STATE_VER] += 1

    def end_state(self) -> None:
        self.u[_U_STATE_VER] += 1

    @property
    def state_version(self) -> int:
        return int(self.u[_U_STATE_VER])

    def read_state(self) -> tuple[int, np.ndarray] | None:
        """(version, copy of the state block), retried while the reply loop is writing; None if never stable."""
        u = self.u
        for _ in range(_SEQLOCK_TRIES):
            v1 = int(u[_U_STATE_VER])
            if v1 & 1:
                continue
            block = self.state.copy()
            if int(u[_U_STATE_VER]) == v1:
                return v1, block
        return None

    # -- rings ----------------------------------------------------------------------------------------
    def record_reply(self, processing_s: float, turnaround_s: float) -> None:
        i = int(self.u[_U_RING])
        self.processing_ring[i % RING] = processing_s
        self.turnaround_ring[i % RING] = turnaround_s
        self.u[_U_RING] = i + 1

    def ring_values(self) -> tuple[np.ndarray, np.ndarray]:
        """(decode-to-send, kernel-receive-to-send) times of the newest replies (up to RING), oldest first."""
        n = int(self.u[_U_RING])
        if n <= RING:
            return self.processing_ring[:n].copy(), self.turnaround_ring[:n].copy()
        i = n % RING
        return (np.concatenate([self.processing_ring[i:], self.processing_ring[:i]]),
                np.concatenate([self.turnaround_ring[i:], self.turnaround_ring[:i]]))

    # -- joint samples (reply side writes, control side drains) ---------------------------------------
    def push_sample(self, rx: float, device_time: float, q: np.ndarray, qd: np.ndarray,
                    tau: np.ndarray | None) -> None:
        """Reply side: one measured state into the next slot, then the count (readers see whole slots only)."""
        i = int(self.u[_U_SAMPLES])
        slot = self.sample_slots[i % SAMPLE_RING]
        d = self.dof
        slot[SA_RX] = rx
        slot[SA_DEVICE_TIME] = device_time
        slot[SA_HAS_TAU] = 0.0 if tau is None else 1.0
        slot[3:3 + d] = q
        slot[3 + d:3 + 2 * d] = qd
        if tau is not None:
            slot[3 + 2 * d:3 + 3 * d] = tau
        self.u[_U_SAMPLES] = i + 1

    @property
    def sample_count(self) -> int:
        """Joint states written so far (the index the next one gets)."""
        return int(self.u[_U_SAMPLES])

    def read_samples(self, start: int, limit: int | None = None) -> tuple[np.ndarray, int, int]:
        """Control side: (the slots from index ``start`` on, oldest first, as rows, the newest ``limit`` at
        most; how many of those were lost (beyond the limit, or overwritten before or while they were copied);
        the index to read from next time)."""
        n = self.sample_count
        window = SAMPLE_RING - 1 if limit is None else max(1, min(int(limit), SAMPLE_RING - 1))
        first = max(start, n - window)  # slot n - RING is the one the writer may be filling now
        if first >= n:
            return np.zeros((0, self.layout.sample_width)), max(0, n - start), n
        idx = np.arange(first, n) % SAMPLE_RING
        rows = self.sample_slots[idx]  # fancy indexing: a copy
        after = self.sample_count
        torn = min(n - first, max(0, after - SAMPLE_RING + 1 - first))  # overwritten while we copied
        return rows[torn:], (first - start) + torn, n

    # -- events ---------------------------------------------------------------------------------------
    def push_event(self, record: dict[str, Any]) -> None:
        """Reply side: one event as JSON in the next slot (truncated messages are cut, never refused)."""
        data = json.dumps(record, default=str).encode()
        room = EVENT_SLOT_BYTES - _EVENT_LEN.size
        if len(data) > room:
            record = dict(record, data={}, message=str(record.get("message", ""))[:room // 2])
            data = json.dumps(record, default=str).encode()[:room]
        i = int(self.u[_U_EVENTS])
        off = (i % EVENT_SLOTS) * EVENT_SLOT_BYTES
        slot = self.events[off:off + EVENT_SLOT_BYTES]
        _EVENT_LEN.pack_into(slot, 0, len(data))
        slot[_EVENT_LEN.size:_EVENT_LEN.size + len(data)] = np.frombuffer(data, dtype=np.uint8)
        self.u[_U_EVENTS] = i + 1

    def pop_events(self) -> list[dict[str, Any]]:
        """Control side: the events since the last call, oldest first; overwritten ones are counted as lost."""
        written = int(self.u[_U_EVENTS])
        start = max(self._events_read, written - EVENT_SLOTS)
        lost = start - self._events_read
        out: list[dict[str, Any]] = []
        for i in range(start, written):
            off = (i % EVENT_SLOTS) * EVENT_SLOT_BYTES
            raw = bytes(self.events[off:off + EVENT_SLOT_BYTES])
            if int(self.u[_U_EVENTS]) - i > EVENT_SLOTS:  # overwritten while we read it
                lost += 1
                continue
            (n,) = _EVENT_LEN.unpack_from(raw, 0)
            try:
                out.append(json.loads(raw[_EVENT_LEN.size:_EVENT_LEN.size + n]))
            except ValueError:
                lost += 1
        self._events_read = written
        self.events_lost_read += lost
        return out


def _tempfile_fd() -> int:
    import tempfile

    fd, path = tempfile.mkstemp(prefix="dpaftg-fri-")
    os.unlink(path)
    return fd
