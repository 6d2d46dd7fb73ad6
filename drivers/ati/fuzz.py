"""Fuzz target ``rdt``: ATI RDT datagrams (documented refusal: ``RdtDecodeError``).

Cases: record datagrams (one record in real-time mode, up to 40 in buffered mode) with random contents and
sequence numbers, broken by the usual mutations (cut inside a record, extended, bits flipped, counts replaced
by int32 extremes, status words with every bit set); requests (the sensor's side) likewise. A record
datagram runs ``decode_records`` and then the driver's own receive path, ``AtiNetFtSensor.handle_datagram``
(sequence tracking, calibration, bias, publishing; no socket), which must never raise: every datagram lands
in exactly one counter, and every published wrench is finite and within what an int32 count can mean.
"""

from __future__ import annotations

import math

import numpy as np

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.devices import DeviceContext
from dpaftg_ctrl.drivers.ati.calibration import Calibration
from dpaftg_ctrl.drivers.ati.config import AtiNetFtConfig
from dpaftg_ctrl.drivers.ati.rdt import (
    RDT_HEADER,
    RECORD_SIZE,
    RdtCommand,
    RdtDecodeError,
    decode_records,
    decode_request,
    encode_record,
    encode_request,
)
from dpaftg_ctrl.drivers.ati.sensor import AtiNetFtSensor
from dpaftg_ctrl.fuzzing.mutate import Mutator
from dpaftg_ctrl.fuzzing.target import Case, FuzzCheckError, FuzzTarget

__all__ = ["RdtTarget"]

SENSOR_IP = "192.0.2.10"
COUNTS_PER_N, COUNTS_PER_NM = 1_000_000.0, 1_000_000.0
_STATUS = (0, 0, 0, 1 << 31, 0xFFFFFFFF, 1 << 3, 1 << 16)


def _record(mut: Mutator, seq: int) -> bytes:
    counts = [mut.integer(-(1 << 31), (1 << 31) - 1) if mut.chance(0.1) else mut.integer(-60_000_000, 60_000_000)
              for _ in range(6)]
    return encode_record(seq, mut.integer(0, (1 << 32) - 1), mut.choice(_STATUS), counts)


class RdtTarget(FuzzTarget):
    name = "rdt"
    documented = (RdtDecodeError,)
    description = "ATI RDT records and requests (drivers/ati/rdt.py) through AtiNetFtSensor.handle_datagram"

    def setup(self) -> None:
        self.config = AtiNetFtConfig(name="ft", robot="arm", host=SENSOR_IP, counts_per_force=COUNTS_PER_N,
                                     counts_per_torque=COUNTS_PER_NM)
        self.bound = (1 << 31) / min(COUNTS_PER_N, COUNTS_PER_NM)

    def _sensor(self) -> AtiNetFtSensor:
        """A fresh driver, as ``connect()`` leaves it (the calibration read, the sensor's address resolved)."""
        sensor = AtiNetFtSensor(self.config, DeviceContext(SimClock()))
        sensor._calibration = Calibration(COUNTS_PER_N, COUNTS_PER_NM, "fuzz")
        sensor._sensor_ip = SENSOR_IP
        sensor.samples.open()  # every published wrench kept, to be checked
        return sensor

    def generate(self, mut: Mutator) -> Case:
        if mut.chance(0.15):  # the sensor's side: a request
            valid = encode_request(mut.choice(list(RdtCommand)), mut.choice((0, 1, 1000, (1 << 32) - 1)))
            kind, data = mut.mutate(valid, max_random=32)
            return Case(kind, ("request", [(SENSOR_IP, data)]))
        datagrams = []
        seq = mut.integer(0, (1 << 32) - 1)
        kinds = []
        for _ in range(mut.integer(1, 6)):
            n = 1 if mut.chance(0.7) else mut.integer(2, 40)
            valid = b"".join(_record(mut, (seq + k) & 0xFFFFFFFF) for k in range(n))
            seq += n if mut.chance(0.9) else mut.choice((-1, 0, 5000, 1 << 31))
            if mut.chance(0.3):
                kind, data = "valid", valid
            else:
                kind, data = mut.mutate(valid, max_random=4096)
            kinds.append(kind)
            datagrams.append((SENSOR_IP if mut.chance(0.95) else "192.0.2.99", data))
        return Case(next((k for k in kinds if k != "valid"), "valid"), ("records", datagrams))

    def run(self, case: Case) -> None:
        direction, datagrams = case.data
        if direction == "request":
            req = decode_request(datagrams[0][1])
            if encode_request(req.command, req.sample_count)[2:] != datagrams[0][1][2:] or \
                    int.from_bytes(datagrams[0][1][:2], "big") != RDT_HEADER:
                raise FuzzCheckError("a request decodes to something that encodes differently")
            return
        sensor = self._sensor()
        refused: RdtDecodeError | None = None
        for k, (source, data) in enumerate(datagrams):
            before = sensor.errors.snapshot()
            sensor.handle_datagram(data, source, float(k) * 1e-3)
            after = sensor.errors.snapshot()
            records = len(data) // RECORD_SIZE if data and len(data) % RECORD_SIZE == 0 else 0
            if source == SENSOR_IP:
                try:
                    decode_records(data)
                except RdtDecodeError as exc:
                    refused = refused or exc
            landed = sum(after[c] - before.get(c, 0) for c in ("received", "late", "duplicate", "implausible",
                                                               "status_errors"))
            expected = records if source == SENSOR_IP and records else 0
            if landed != expected and not (expected == 0 and after["malformed"] + after["foreign"]
                                           == before.get("malformed", 0) + before.get("foreign", 0) + 1):
                raise FuzzCheckError(f"a datagram of {len(data)} bytes from {source} landed in {landed} "
                                     f"counters, expected {expected or 'malformed/foreign'}")
            for wrench in sensor.samples.drain():
                values = np.concatenate([wrench.force, wrench.torque])
                if not np.all(np.isfinite(values)) or np.abs(values).max() > self.bound:
                    raise FuzzCheckError(f"the driver published the wrench {values}")
            if min(after.values()) < 0:
                raise FuzzCheckError(f"a counter went negative: {after}")
            if not math.isfinite(sensor._last_rx):
                raise FuzzCheckError("the receive time is no longer finite")
        if refused is not None:
            raise refused
