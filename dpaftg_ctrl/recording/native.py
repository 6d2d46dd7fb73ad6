"""Every device of a connected cell at its native rate into one episode, with nothing commanded.

The hand-guided recording (``dpaftg record``, docs/lab-demonstrations.md): the arms move under the
controller's own hand-guiding mode and FRI only monitors, so this recorder never calls ``command_velocity``,
``stop`` or ``command`` on anything. It does not poll: :meth:`NativeRecorder.start` starts every device's
capture (dpaftg_ctrl.devices: each sample, as its driver receives it, goes into the device's bounded sample
queue), and one thread drains the queues (``drain_hz``; the queues hold seconds, so the thread may fall far
behind under load and still lose nothing) and is the episode's only writer (EpisodeWriter is
single-producer):

- ``joints/<robot>``: every JointState (``q``, ``qd``, ``tau`` (NaN where not reported), ``device_t``, the
  controller's own time stamp, NaN where none), at the robot's send rate (FRI: 200 Hz at 5 ms);
- ``wrench/<sensor>``: every F/T sample (the sensor's native rate);
- ``camera/<name>``: every frame's ``color`` (the camera's frame rate);
- ``gripper/<name>``: every GripperState (``width``, ``force``, ``grasped``; the ODrive's encoder rate);
- the robots' events (``drain_events``: FRI session changes, quality) as the episode's events.

Each row is the sample's own host stamp on the cell clock, less the episode's start (``clock_origin_s``).
Samples a full queue had to drop are counted by the device (``capture_overflow``) and reported per stream
(``recording.streams.<stream>.overflow``, printed by ``dpaftg record`` and ``dpaftg data info``), never
dropped silently. Rows are handed to storage every ``flush_s``, so a kill loses at most that much; the
episode stays ``complete: false`` (``status: recording``) until :meth:`finish` derives the ``control`` stream
the datasets read and closes it.

``control`` (the collect format, at the cell's control rate, on the span every robot covers): ``q`` interpolated
from the joint streams, ``qd`` its difference, ``action`` = ``command`` = the joint-velocity commands that take
the arm from ``q[k]`` to ``q[k+1]`` (zero at the last tick), ``gripper_cmd`` the measured width, ``wrench`` the
newest F/T sample at each tick, ``phase`` = ``skill`` = -1 (unlabelled).

The devices' own counters (``health()``: samples received, commands sent, ...) are kept at the start and the
end (``recording.devices``), with the span from start to stop (``recording.duration_s``), so that a reader
can tell the samples a device delivered from those recorded, and see that no position command left for an
arm while it was guided.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["NativeRecorder", "StreamCount", "stream_rates"]

OVERFLOW = "capture_overflow"  # the device contract's counter of samples a full capture queue dropped


@dataclass
class StreamCount:
    rows: int = 0
    first: float = math.nan
    last: float = math.nan

    def add(self, t: float) -> None:
        if self.rows == 0:
            self.first = t
        self.last = t
        self.rows += 1

    @property
    def rate_hz(self) -> float | None:
        return (self.rows - 1) / (self.last - self.first) if self.rows > 1 and self.last > self.first else None


class NativeRecorder:
    """Records a connected ``cell`` into ``writer`` (an EpisodeWriter) from :meth:`start` to :meth:`finish`."""

    def __init__(self, cell: Any, writer: Any, *, drain_hz: float = 100.0, flush_s: float = 0.5,
                 on_poll: Callable[[], None] | None = None) -> None:
        """``on_poll``: called once per drain on the recording thread (a trigger watching a device)."""
        self.cell = cell
        self.writer = writer
        self.period = 1.0 / drain_hz
        self.flush_s = flush_s
        self.on_poll = on_poll
        self.t0 = math.nan
        self._counts: dict[str, StreamCount] = {}
        self._from: dict[str, float] = {}  # per device: its stream keeps samples stamped from here on
        self._errors: dict[str, int] = {}
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self._counters_start: dict[str, dict[str, float]] = {}
        self.error: BaseException | None = None
        self._joints: dict[str, list[tuple[float, np.ndarray]]] = {r: [] for r in cell.robots}
        self._wrench: dict[str, list[tuple[float, np.ndarray]]] = {s: [] for s in cell.force_sensors}
        self._width: dict[str, list[tuple[float, float]]] = {g: [] for g in cell.grippers}
        self._streams = ([(f"joints/{n}", d, self._joint_row) for n, d in cell.robots.items()]
                         + [(f"wrench/{n}", d, self._wrench_row) for n, d in cell.force_sensors.items()]
                         + [(f"camera/{n}", d, self._frame_row) for n, d in cell.cameras.items()]
                         + [(f"gripper/{n}", d, self._gripper_row) for n, d in cell.grippers.items()])

    @property
    def counts(self) -> dict[str, StreamCount]:
        return dict(self._counts)

    def start(self) -> None:
        # the capture first, then the origin, then each device's counters: a device's stream keeps only the
        # samples stamped after its counters were read, so that "delivered" (counters) and "recorded" (rows)
        # cover the same samples however long reading every device's health takes on a loaded machine
        for _, dev, _ in self._streams:
            dev.start_capture()
        self.t0 = self.cell.clock.now()
        self._counters_start = self._counters(self._from)
        self.writer.set_attrs(clock_origin_s=self.t0, status="recording")
        self._thread = threading.Thread(target=self._run, name="dpaftg-record", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_s
        try:
            while not self._halt.is_set():
                t_poll = time.monotonic()
                self.poll_once()
                if self.on_poll is not None:
                    self.on_poll()
                if t_poll >= next_flush:  # the slow work twice a second, not every drain
                    self._events()
                    self.writer.flush(wait=False)
                    next_flush = t_poll + self.flush_s
                delay = self.period - (time.monotonic() - t_poll)
                if delay > 0:
                    self._halt.wait(delay)
        except BaseException as exc:  # reported by stop(); the devices keep running
            self.error = exc

    def poll_once(self) -> None:
        """Drain every device once and append its samples (the recording thread, or a test driving it)."""
        t0 = self.t0
        for stream, dev, row in self._streams:
            try:
                samples = dev.drain()
            except Exception:
                self._errors[stream] = self._errors.get(stream, 0) + 1
                continue
            first = self._from.get(dev.name, t0)
            for s in samples:
                if s.stamp < first:
                    continue
                t = s.stamp - t0
                row(stream, dev.name, t, s)
                self._counts.setdefault(stream, StreamCount()).add(t)

    def _joint_row(self, stream: str, name: str, t: float, s: Any) -> None:
        tau = s.tau if s.tau is not None else np.full(len(s.q), np.nan)
        dev = math.nan if s.device_stamp is None else float(s.device_stamp)
        self.writer.append(stream, t, q=s.q, qd=s.qd, tau=tau, device_t=dev)
        self._joints[name].append((t, np.array(s.q)))

    def _wrench_row(self, stream: str, name: str, t: float, s: Any) -> None:
        self.writer.append(stream, t, force=s.force, torque=s.torque)
        self._wrench[name].append((t, s.as_vector()))

    def _frame_row(self, stream: str, name: str, t: float, f: Any) -> None:
        self.writer.append(stream, t, color=f.color)

    def _gripper_row(self, stream: str, name: str, t: float, g: Any) -> None:
        self.writer.append(stream, t, width=g.width, force=g.force, grasped=bool(g.grasped))
        self._width[name].append((t, g.width))

    def _events(self) -> None:
        for robot in self.cell.robots.values():
            drain = getattr(robot, "drain_events", None)
            if callable(drain):
                for ev in drain():
                    self.writer.add_event({**ev.to_dict(), "stamp": ev.stamp - self.t0})

    def stop(self) -> None:
        """Stop draining (the episode stays open, the devices keep capturing); raises what the recording
        thread raised."""
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self.error is not None:
            raise RuntimeError(f"recording failed: {self.error}") from self.error

    def finish(self, complete: bool = True, **attrs: Any) -> dict[str, Any]:
        """Stop, derive ``control`` (when complete and every robot has samples) and close the episode."""
        try:
            self.stop()
            duration = self.cell.clock.now() - self.t0
            self.poll_once()  # what arrived since the thread's last drain
        finally:
            for _, dev, _ in self._streams:
                dev.stop_capture()
        self._events()
        end = self._counters()
        streams: dict[str, dict[str, Any]] = {}
        for stream, dev, _ in self._streams:
            c = self._counts.get(stream, StreamCount())
            lost = end.get(dev.name, {}).get(OVERFLOW, 0) - self._counters_start.get(dev.name, {}).get(OVERFLOW, 0)
            streams[stream] = {"rows": c.rows, "rate_hz": c.rate_hz, "overflow": int(lost)}
        summary = {"duration_s": duration, "streams": dict(sorted(streams.items())),
                   "read_errors": dict(self._errors),
                   "devices": {n: {"start": self._counters_start.get(n, {}), "end": c} for n, c in end.items()}}
        if complete:
            why = self._write_control()
            if why is not None:
                complete = False
                summary["incomplete_reason"] = why
        status = "complete" if complete else attrs.pop("status", "incomplete")
        self.writer.close(complete=complete, status=status, recording=summary, **attrs)
        return summary

    def _counters(self, read_at: dict[str, float] | None = None) -> dict[str, dict[str, float]]:
        """Every device's numeric health counters and figures (received, frames, commands sent, ...);
        ``read_at`` gets the clock's time at which each device's were read."""
        out: dict[str, dict[str, float]] = {}
        for dev in self.cell.devices():
            if read_at is not None:
                read_at[dev.name] = self.cell.clock.now()
            try:
                h = dev.health()
            except Exception:
                continue
            vals = {**dict(h.errors), **dict(h.detail)}
            out[dev.name] = {k: v for k, v in vals.items() if isinstance(v, int | float) and not isinstance(v, bool)}
        return out

    def _write_control(self) -> str | None:
        cfg = self.cell.config
        dt = 1.0 / cfg.rates.control_hz
        tracks = {}
        for name, rows in self._joints.items():
            if len(rows) < 2:
                return f"robot '{name}' gave {len(rows)} joint samples"
            tracks[name] = (np.array([r[0] for r in rows]), np.stack([r[1] for r in rows]))
        if not tracks:
            return "the cell has no robot"
        start = max(t[0] for t, _ in tracks.values())
        end = min(t[-1] for t, _ in tracks.values())
        n = math.floor((end - start) / dt + 1e-9) + 1
        if n < 2:
            return f"the robots' joint streams overlap for {max(end - start, 0.0):.3f} s only"
        grid = start + dt * np.arange(n)
        q = np.concatenate([np.column_stack([np.interp(grid, t, qs[:, j]) for j in range(qs.shape[1])])
                            for t, qs in tracks.values()], axis=1)
        cmd = np.vstack([np.diff(q, axis=0) / dt, np.zeros((1, q.shape[1]))])
        qd = np.vstack([np.zeros((1, q.shape[1])), np.diff(q, axis=0) / dt])
        held = []
        for rows in self._wrench.values():
            if rows:
                ts = np.array([r[0] for r in rows])
                vec = np.stack([r[1] for r in rows])
                held.append(vec[np.clip(np.searchsorted(ts, grid, side="right") - 1, 0, len(ts) - 1)])
            else:
                held.append(np.zeros((n, 6)))
        widths = []
        for name, rows in self._width.items():
            if rows:
                widths.append(np.interp(grid, [r[0] for r in rows], [r[1] for r in rows]))
            else:
                widths.append(np.full(n, float(self.cell.grippers[name].max_width)))
        wrench = np.concatenate(held, axis=1) if held else np.zeros((n, 0))
        gcmd = np.column_stack(widths) if widths else np.zeros((n, 0))
        for k in range(n):
            self.writer.append("control", float(grid[k]), action=cmd[k], command=cmd[k], gripper_cmd=gcmd[k],
                               q=q[k], qd=qd[k], wrench=wrench[k], phase=-1, skill=-1)
        return None


def stream_rates(episode: Any) -> dict[str, dict[str, Any]]:
    """Per stream of a stored episode: rows, span, mean rate and the gaps (intervals longer than twice the mean
    period), the figures ``dpaftg data info`` prints. A stream with the device's own time stamps (``device_t``,
    FRI's controller time) is timed by them (``clock: device``), else by the host stamps ``t``."""
    out: dict[str, dict[str, Any]] = {}
    for stream in episode.streams:
        t = np.asarray(episode.field(stream, "t"), dtype=np.float64)
        row: dict[str, Any] = {"rows": int(t.size), "clock": "host"}
        if t.size:
            row.update(start_s=float(t[0]), end_s=float(t[-1]))
        clock_t = t
        if "device_t" in episode.group[stream]:
            dev = np.asarray(episode.field(stream, "device_t"), dtype=np.float64)
            if dev.size == t.size and dev.size and np.all(np.isfinite(dev)):
                clock_t, row["clock"] = dev, "device"
        if t.size > 2 and clock_t[-1] > clock_t[0]:
            period = (clock_t[-1] - clock_t[0]) / (t.size - 1)
            row["rate_hz"] = 1.0 / period
            d = np.diff(clock_t)
            big = np.flatnonzero(d > 2.0 * period)
            row["gaps"] = int(big.size)
            row["longest_gap_s"] = float(d.max()) if big.size else 0.0
            row["gap_at_s"] = [round(float(t[i]), 4) for i in big[np.argsort(-d[big])][:3]]
        out[stream] = row
    return out
