"""The ATI driver against its emulator over real UDP on loopback: values, faults, bias, fuzzing."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.devices import DeviceContext, DeviceError
from dpaftg_ctrl.drivers.ati.config import AtiNetFtConfig
from dpaftg_ctrl.drivers.ati.emulator import AtiRdtEmulator
from dpaftg_ctrl.drivers.ati.rdt import RECORD_SIZE, StatusBit, encode_record, encode_request
from dpaftg_ctrl.drivers.ati.sensor import AtiNetFtSensor

LOAD = [1.5, -2.0, 30.0, 0.1, -0.2, 0.3]


def wait_until(cond, timeout=2.0, step=0.002):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


@pytest.fixture
def emulator():
    with AtiRdtEmulator(rate_hz=1000) as emu:
        emu.set_load(LOAD)
        yield emu


def make_sensor(emu: AtiRdtEmulator, **kw) -> AtiNetFtSensor:
    kw.setdefault("calibration_xml", emu.xml_url)
    cfg = AtiNetFtConfig(name="ft", robot="arm", host="127.0.0.1", port=emu.port, **kw)
    return AtiNetFtSensor(cfg, DeviceContext(clock=WallClock()))


def test_streams_the_load_in_si_units_at_the_sensor_rate(emulator):
    with make_sensor(emulator) as sensor:
        time.sleep(0.5)
        w = sensor.read()
        assert np.allclose(w.as_vector(), LOAD, atol=1e-6)
        assert w.frame == "ft_sensor"
        health = sensor.health()
        assert health.state == "streaming"
        assert health.errors["lost"] == 0 and sensor.dropped() == 0
        assert 800 < health.detail["rate_hz"] < 1200
        assert health.detail["calibration"] == emulator.xml_url
    # The stop request is a UDP datagram: the emulator's thread may read it a moment after close() returns.
    assert emulator.requests[0] == 0x0002
    assert wait_until(lambda: emulator.requests[-1] == 0x0000)  # ... stop


def test_yaml_override_replaces_the_calibration(emulator):
    with make_sensor(emulator, counts_per_force=2e6, counts_per_torque=1e6, calibration_xml=None) as sensor:
        assert wait_until(lambda: sensor.read() is not None)
        assert np.allclose(sensor.read().force, np.array(LOAD[:3]) / 2)


def test_lost_and_reordered_records_are_counted(emulator):
    with make_sensor(emulator) as sensor:
        assert wait_until(lambda: sensor.read() is not None)
        emulator.skip_sequences(5)
        assert wait_until(lambda: sensor.health().errors["lost"] == 5)
        emulator.swap_next()
        assert wait_until(lambda: sensor.health().errors["late"] == 1)
        time.sleep(0.01)
        assert sensor.health().errors["lost"] == 5  # the swapped pair was a reorder, not a loss


def test_stopped_stream_is_stale_within_one_control_period_and_restarts(emulator):
    with make_sensor(emulator, restart_after=0.2) as sensor:
        assert wait_until(lambda: sensor.health().state == "streaming")
        emulator.pause()
        time.sleep(1 / 60)
        health = sensor.health()
        assert health.state == "stale" and health.is_stale(sensor.config.stale_after)
        emulator.reboot()  # the sensor power-cycles: forgets the client, sequence from 0
        emulator.resume()
        assert wait_until(lambda: sensor.health().errors["restarts"] >= 1)
        assert wait_until(lambda: sensor.health().state == "streaming")


def test_error_status_is_a_fault_and_its_records_are_withheld(emulator):
    with make_sensor(emulator) as sensor:
        assert wait_until(lambda: sensor.read() is not None)
        emulator.set_status(int(StatusBit.ANY_ERROR | StatusBit.GAGE_OUT_OF_RANGE))
        assert wait_until(lambda: sensor.health().state.startswith("fault"))
        assert "gage_out_of_range" in sensor.health().state
        before = sensor.read()
        time.sleep(0.05)
        assert sensor.read() is before  # nothing published while the sensor reports an error
        assert sensor.health().errors["status_errors"] > 10
        emulator.set_status(0)
        assert wait_until(lambda: sensor.health().state == "streaming")


def test_software_and_device_bias(emulator):
    with make_sensor(emulator) as sensor:
        assert wait_until(lambda: sensor.read() is not None)
        time.sleep(0.05)
        sensor.tare()
        time.sleep(0.02)
        assert np.allclose(sensor.read().as_vector(), 0, atol=1e-6)
        assert np.allclose(sensor.bias, LOAD)
    with make_sensor(emulator, bias="device") as sensor:
        assert wait_until(lambda: sensor.read() is not None)
        sensor.tare()
        assert wait_until(lambda: np.allclose(sensor.read().as_vector(), 0, atol=1e-6))
        assert 0x0042 in emulator.requests and np.allclose(sensor.bias, 0)


def test_connect_without_a_sensor_fails_clearly():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        cfg = AtiNetFtConfig(name="ft", robot="arm", host="127.0.0.1", port=port, counts_per_force=1e6,
                             counts_per_torque=1e6, connect_timeout=0.1)
        sensor = AtiNetFtSensor(cfg, DeviceContext(clock=WallClock()))
        with pytest.raises(DeviceError, match="no RDT record"):
            sensor.connect()
        assert not sensor.connected


def _fuzz_frames(rng: np.random.Generator, n: int) -> list[bytes]:
    good = encode_record(1, 1, 0, [1, 2, 3, 4, 5, 6])
    frames = []
    for i in range(n):
        kind = i % 5
        if kind == 0:  # random bytes of random length
            frames.append(rng.bytes(int(rng.integers(0, 120))))
        elif kind == 1:  # truncated record
            frames.append(good[: int(rng.integers(0, RECORD_SIZE))])
        elif kind == 2:  # record-sized noise (random sequence numbers, status, counts)
            frames.append(rng.bytes(RECORD_SIZE * int(rng.integers(1, 3))))
        elif kind == 3:  # a request where a record belongs (wrong message)
            frames.append(encode_request(int(rng.integers(0, 0xFFFF))))
        else:  # a record with an old, repeated sequence number
            frames.append(encode_record(int(rng.integers(0, 50)), 0, 0, [0] * 6))
    return frames


def _outcomes(sensor: AtiNetFtSensor) -> int:
    """Records and datagrams accounted for: each one is received or lands in exactly one drop counter."""
    return sensor.health().errors["received"] + sensor.dropped()


def _expected_counts(frames: list[bytes]) -> int:
    return sum(len(f) // RECORD_SIZE if f and len(f) % RECORD_SIZE == 0 else 1 for f in frames)


def test_fuzzing_10000_frames_is_counted_and_never_escapes(emulator):
    rng = np.random.default_rng(7)
    frames = _fuzz_frames(rng, 10_000)
    with make_sensor(emulator) as sensor:
        assert wait_until(lambda: sensor.read() is not None)
        emulator.pause()
        time.sleep(0.05)
        before = sensor.health().errors
        start_total = _outcomes(sensor)
        for i in range(0, len(frames), 200):  # paced so that the kernel's receive buffer never overflows
            for f in frames[i:i + 200]:
                emulator.send_raw(f)
            expected = start_total + _expected_counts(frames[: i + 200])
            assert wait_until(lambda e=expected: _outcomes(sensor) >= e, timeout=5.0)
        after = sensor.health().errors
        counted = _outcomes(sensor) - start_total
        assert counted == _expected_counts(frames)
        assert after["malformed"] - before["malformed"] >= 4000
        assert sensor.dropped() > 9000
        # a foreign sender's datagrams reach the socket and are counted, not decoded
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            other.bind(("127.0.0.2", 0))
            port = sensor._sock.getsockname()[1]
            for _ in range(10):
                other.sendto(encode_record(10**6, 0, 0, [9] * 6), ("127.0.0.1", port))
        assert wait_until(lambda: sensor.health().errors["foreign"] == 10)
        # the thread survived and follows the real stream again
        emulator.resume()
        assert wait_until(lambda: np.allclose(sensor.read().as_vector(), LOAD, atol=1e-6)
                          and sensor.health().age_s < 0.01)
        assert sensor._thread.is_alive()
