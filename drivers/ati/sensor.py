"""ATI Axia / Net F/T force-torque sensor over RDT (UDP), behind the ForceSensor interface.

One receive thread per sensor reads RDT datagrams as they come (>= 1 kHz), checks their source and size,
tracks ``rdt_sequence`` for loss, reordering and duplicates, converts counts to N and N m with the
calibration, subtracts the software bias and publishes the newest :class:`~dpaftg_ctrl.types.Wrench` (and,
while a recorder captures, every one into the device's sample queue, for ``drain()``).
A record whose status word has the error bit set is counted and not published: the stream then goes stale
and the safety monitor stops the cell, rather than acting on a reading the sensor itself disowns.
When records stop for ``restart_after`` seconds the start request is sent again (the sensor may have
rebooted); the health state turns ``stale`` as soon as the newest sample is older than ``stale_after``.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections import deque
from typing import Any

import numpy as np

from dpaftg_ctrl.devices import DeviceContext, DeviceError, ForceSensor, LatestSample
from dpaftg_ctrl.timing import StreamMeter
from dpaftg_ctrl.types import Wrench

from .calibration import Calibration, CalibrationError, load_calibration
from .config import AtiNetFtConfig
from .rdt import RdtCommand, RdtDecodeError, RdtRecord, SequenceTracker, decode_records, decode_status, encode_request

__all__ = ["AtiNetFtSensor"]

COUNTERS = ("received", "lost", "late", "duplicate", "implausible", "malformed", "foreign", "status_errors",
            "resyncs", "restarts", "socket_errors")
DROP_COUNTERS = ("late", "duplicate", "implausible", "malformed", "foreign", "status_errors")
TARE_WINDOW = 32  # raw samples averaged by a software tare



class AtiNetFtSensor(ForceSensor):
    def __init__(self, config: AtiNetFtConfig, context: DeviceContext) -> None:
        super().__init__(config.name, context.clock)
        self.config = config
        for name in COUNTERS:
            self.errors.inc(name, 0)
        self._latest: LatestSample[Wrench] = LatestSample()
        self._meter = StreamMeter()
        self._tracker = SequenceTracker(config.max_sequence_gap)
        self._recent_raw: deque[np.ndarray] = deque(maxlen=TARE_WINDOW)
        self._raw_lock = threading.Lock()
        self._bias = np.zeros(6)
        self._calibration: Calibration | None = None
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._first_record = threading.Event()
        self._sensor_ip = ""
        self._last_rx = 0.0
        self._last_status = 0
        self._last_rdt_sequence: int | None = None

    # -- lifecycle ----------------------------------------------------------------------------------
    def _open(self) -> None:
        cfg = self.config
        try:
            self._calibration = load_calibration(cfg.calibration_xml, cfg.host, cfg.counts_per_force,
                                                 cfg.counts_per_torque)
            self._sensor_ip = socket.gethostbyname(cfg.host)
        except (CalibrationError, OSError) as exc:
            raise DeviceError(f"force sensor '{self.name}': {exc}") from exc
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind((cfg.bind_host, 0))
            sock.settimeout(0.05)
        except OSError as exc:
            sock.close()
            raise DeviceError(f"force sensor '{self.name}': cannot bind {cfg.bind_host}: {exc}") from exc
        self._sock = sock
        self._latest.clear()
        self._meter.reset()
        self._tracker.reset()
        self._recent_raw.clear()
        self._bias = np.zeros(6)
        self._stop_event.clear()
        self._first_record.clear()
        self._last_rx = self.clock.now()
        self._send(RdtCommand.START_REALTIME)
        self._thread = threading.Thread(target=self._receive_loop, name=f"rdt-{self.name}", daemon=True)
        self._thread.start()
        if not self._first_record.wait(cfg.connect_timeout):
            self._shutdown()
            raise DeviceError(f"force sensor '{self.name}': no RDT record from {cfg.host}:{cfg.port} within "
                              f"{cfg.connect_timeout} s (address, cabling, RDT enabled on the sensor?)")

    def _close(self) -> None:
        self._shutdown()

    def _shutdown(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(DeviceError):
                self._send(RdtCommand.STOP)
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _send(self, command: RdtCommand, count: int = 0) -> None:
        sock = self._sock
        if sock is None:
            return
        try:
            sock.sendto(encode_request(command, count), (self._sensor_ip, self.config.port))
        except OSError as exc:
            self.errors.inc("socket_errors")
            raise DeviceError(f"force sensor '{self.name}': cannot send RDT {command.name}: {exc}") from exc

    # -- receive thread -----------------------------------------------------------------------------
    def _receive_loop(self) -> None:
        sock = self._sock
        assert sock is not None
        while not self._stop_event.is_set():
            try:
                data, addr = sock.recvfrom(4096)
            except TimeoutError:
                self._maybe_restart()
                continue
            except OSError:
                if self._stop_event.is_set():
                    return
                self.errors.inc("socket_errors")
                self._stop_event.wait(0.01)
                continue
            now = self.clock.now()
            self.handle_datagram(data, addr[0], now)
            self._maybe_restart()

    def handle_datagram(self, data: bytes, source_ip: str, now: float) -> None:
        """Decode one datagram and publish its records. Never raises: every reject is counted."""
        if source_ip != self._sensor_ip:
            self.errors.inc("foreign")
            return
        try:
            records = decode_records(data)
        except RdtDecodeError:
            self.errors.inc("malformed")
            return
        for record in records:
            self._accept(record, now)

    def _accept(self, record: RdtRecord, now: float) -> None:
        verdict, lost = self._tracker.classify(record.rdt_sequence)
        if verdict == "resync":
            self.errors.inc("resyncs")
        elif verdict == "late":  # a reordered record: it was counted lost, it is not; too old to publish
            self.errors.inc("late")
            self.errors.inc("lost", -1)
            return
        elif verdict != "new":
            self.errors.inc(verdict)
            return
        if lost:
            self.errors.inc("lost", lost)
        self._last_rx = now
        self._last_status = record.status
        self._last_rdt_sequence = record.rdt_sequence
        if record.error:
            self.errors.inc("status_errors")
            return
        assert self._calibration is not None
        raw = np.array(self._calibration.to_si(record.counts))
        with self._raw_lock:
            self._recent_raw.append(raw)
            bias = self._bias
        wrench = Wrench.from_vector(now, raw - bias, frame=self.config.frame)
        self._latest.put(wrench)
        self.samples.put(wrench)
        self.errors.inc("received")
        self._meter.record(now)
        self._first_record.set()

    def _maybe_restart(self) -> None:
        if self.clock.now() - self._last_rx > self.config.restart_after and not self._stop_event.is_set():
            self._tracker.reset()
            self._last_rx = self.clock.now()
            self.errors.inc("restarts")
            with contextlib.suppress(DeviceError):
                self._send(RdtCommand.START_REALTIME)

    # -- ForceSensor --------------------------------------------------------------------------------
    def _read(self) -> Wrench | None:
        return self._latest.get()

    def _latest_stamp(self) -> float | None:
        sample = self._latest.get()
        return None if sample is None else sample.stamp

    def _tare(self) -> None:
        if self.config.bias == "device":
            with self._raw_lock:
                self._bias = np.zeros(6)
            self._send(RdtCommand.SET_SOFTWARE_BIAS)
            return
        with self._raw_lock:
            if not self._recent_raw:
                raise DeviceError(f"force sensor '{self.name}': no sample to tare against yet")
            self._bias = np.mean(np.stack(self._recent_raw), axis=0)

    @property
    def bias(self) -> np.ndarray:
        with self._raw_lock:
            return self._bias.copy()

    def dropped(self) -> int:
        """Datagrams and records rejected so far (every reason that is not a loss on the wire)."""
        counts = self.errors.snapshot()
        return sum(counts.get(k, 0) for k in DROP_COUNTERS)

    # -- health -------------------------------------------------------------------------------------
    def _state(self) -> str:
        if not self.connected:
            return "closed"
        if self._last_status & (1 << 31):
            return "fault: " + ",".join(decode_status(self._last_status))
        sample = self._latest.get()
        if sample is None:
            return "waiting"
        if self.clock.now() - sample.stamp > self.config.stale_after:
            return "stale"
        return "streaming"

    def _detail(self) -> dict[str, Any]:
        detail: dict[str, Any] = dict(self._meter.summary())
        detail.update(status=f"0x{self._last_status:08x}", status_bits=decode_status(self._last_status),
                      rdt_sequence=self._last_rdt_sequence, dropped=self.dropped(),
                      calibration=None if self._calibration is None else self._calibration.source,
                      sensor=f"{self.config.host}:{self.config.port}")
        return detail
