"""The device contract of dpaftg_ctrl.devices, checked for every implementation (see harness.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from harness import Harness, wait_for_sample, wait_until_ready

from dpaftg_ctrl.devices import Camera, DeviceHealth, DeviceNotConnectedError, ForceSensor, Gripper, Robot
from dpaftg_ctrl.types import Frame, GripperCommand, GripperState, JointState, Wrench

SAMPLE_TYPES = {Robot: JointState, ForceSensor: Wrench, Camera: Frame, Gripper: GripperState}


def test_read_before_connect_raises(any_harness: Harness):
    h = any_harness
    with pytest.raises(DeviceNotConnectedError):
        h.device.read()


def test_lifecycle_is_idempotent_and_health_follows(any_harness: Harness):
    h = any_harness
    dev = h.device
    assert not dev.health().connected
    dev.connect()
    dev.connect()
    assert dev.connected and dev.health().connected
    dev.close()
    dev.close()
    assert not dev.connected and not dev.health().connected
    with pytest.raises(DeviceNotConnectedError):
        dev.read()


def test_context_manager_connects_and_closes(any_harness: Harness):
    h = any_harness
    with h.device as dev:
        assert dev.connected
    assert not h.device.connected
    with pytest.raises(RuntimeError), h.device:
        raise RuntimeError("boom")
    assert not h.device.connected


def test_samples_are_typed_stamped_and_monotonic(any_harness: Harness):
    h = any_harness
    with h.device as dev:
        sample = wait_for_sample(h)
        expected = next(t for base, t in SAMPLE_TYPES.items() if isinstance(dev, base))
        assert isinstance(sample, expected)
        assert math.isfinite(sample.stamp)
        stamps = [sample.stamp]
        for _ in range(5):
            h.advance(0.02)
            s = dev.read()
            assert s is not None
            stamps.append(s.stamp)
        assert all(b >= a for a, b in itertools.pairwise(stamps)), stamps
        assert stamps[-1] > stamps[0], "no new sample after time passed"


def test_health_reports_age_and_counters(any_harness: Harness):
    h = any_harness
    with h.device as dev:
        wait_for_sample(h)
        health = dev.health()
        assert isinstance(health, DeviceHealth)
        assert health.connected
        assert health.age_s is not None and health.age_s >= 0
        assert all(isinstance(k, str) and isinstance(v, int) for k, v in health.errors.items())


def test_robot_refuses_bad_commands(robot_harness: Harness):
    h = robot_harness
    dev = h.device
    assert isinstance(dev, Robot)
    with pytest.raises(DeviceNotConnectedError):
        dev.command_velocity(np.zeros(dev.dof))
    with dev:
        wait_for_sample(h)
        for bad in (np.full(dev.dof, np.nan), np.zeros(dev.dof + 1), dev.velocity_limits * 1.5,
                    np.array([np.inf] + [0.0] * (dev.dof - 1))):
            with pytest.raises(ValueError):
                dev.command_velocity(bad)


def test_robot_moves_on_command_and_stops(robot_harness: Harness):
    h = robot_harness
    dev = h.device
    with dev:
        s0 = wait_until_ready(h)
        qd = np.zeros(dev.dof)
        qd[-1] = 0.2 * dev.velocity_limits[-1]
        for _ in range(10):
            dev.command_velocity(qd)
            h.advance(1 / 60)
        s1 = dev.read()
        assert s1.q[-1] > s0.q[-1], "the last joint did not move under a positive velocity command"
        dev.stop()
        for _ in range(60):
            h.advance(1 / 60)
        s2 = dev.read()
        h.advance(0.1)
        s3 = dev.read()
        assert np.allclose(s3.q, s2.q, atol=2e-3), "the robot kept moving after stop()"
    dev.stop()  # stop on a closed device is safe


def test_force_sensor_tare_zeroes_a_static_load(force_sensor_harness: Harness):
    h = force_sensor_harness
    dev = h.device
    assert isinstance(dev, ForceSensor)
    with pytest.raises(DeviceNotConnectedError):
        dev.tare()
    with dev:
        wait_for_sample(h)
        dev.tare()
        h.advance(0.05)
        w = dev.read()
        if h.static:
            assert np.linalg.norm(w.force) < h.static_tolerance, w.force


def test_camera_frames_match_the_configured_size(camera_harness: Harness):
    h = camera_harness
    dev = h.device
    assert isinstance(dev, Camera)
    with dev:
        frame = wait_for_sample(h, timeout=5.0)
        assert frame.color.shape == (dev.height, dev.width, 3)
        assert frame.color.dtype == np.uint8
        assert frame.intrinsics.width == dev.width and frame.intrinsics.height == dev.height


def test_gripper_refuses_bad_commands_and_moves(gripper_harness: Harness):
    h = gripper_harness
    dev = h.device
    assert isinstance(dev, Gripper)
    with dev:
        s0 = wait_for_sample(h)
        assert 0 <= s0.width <= dev.max_width + 1e-6
        with pytest.raises(ValueError):
            dev.command(GripperCommand(dev.max_width * 2))
        with pytest.raises(ValueError):
            dev.command("open")  # type: ignore[arg-type]
        target = 0.5 * dev.max_width
        for _ in range(120):
            dev.command(GripperCommand(target))
            h.advance(1 / 60)
        assert abs(dev.read().width - target) < 0.1 * dev.max_width
        dev.stop()


# -- capture: every sample, for a recorder (devices.py "Every sample") ---------------------------------------

STAMP_TOL = 1e-6  # a driver may rebuild a sample for drain() (FRI: from its shared ring): same stamp, to rounding


def _distinct_reads(h: Harness, n: int, timeout: float = 3.0, step: float = 0.01) -> dict[float, object]:
    """Advance until ``read()`` has shown ``n`` distinct samples (by stamp); fail after ``timeout`` s."""
    seen: dict[float, object] = {}
    t = 0.0
    while len(seen) < n:
        if t > timeout:
            raise AssertionError(f"{h.device.name}: {len(seen)} distinct samples within {timeout} s, wanted {n}")
        h.advance(step)
        t += step
        s = h.device.read()
        if s is not None:
            seen.setdefault(s.stamp, s)
    return seen


def test_capture_needs_a_connected_device(any_harness: Harness):
    dev = any_harness.device
    with pytest.raises(DeviceNotConnectedError):
        dev.start_capture()
    with pytest.raises(DeviceNotConnectedError):
        dev.drain()
    dev.stop_capture()  # safe on a closed device
    assert not dev.capturing


def test_drain_hands_over_every_sample_once_in_order(any_harness: Harness):
    """Every sample the device produced while capturing, oldest first, none twice, each with its own stamp:
    at least every distinct sample that the newest-sample reads saw meanwhile (a recorder polling read()
    keeps only those), and nothing dropped."""
    h = any_harness
    with h.device as dev:
        wait_for_sample(h)
        dev.start_capture()
        assert dev.capturing
        drained: list = []
        seen = {}
        for i in range(25):
            h.advance(0.01)
            s = dev.read()
            if s is not None:
                seen.setdefault(s.stamp, s)
            if i % 3 == 2:
                drained += dev.drain()
        drained += dev.drain()
        expected = next(t for base, t in SAMPLE_TYPES.items() if isinstance(dev, base))
        assert len(drained) >= 2 and all(isinstance(s, expected) for s in drained)
        stamps = np.array([s.stamp for s in drained])
        assert np.all(np.diff(stamps) > 0), "drain() gave a sample twice or out of order"
        read_after = [t for t in seen if t >= stamps[0] - STAMP_TOL and t <= stamps[-1] + STAMP_TOL]
        missing = [t for t in read_after if np.abs(stamps - t).min() > STAMP_TOL]
        assert not missing, f"samples read() showed but drain() never gave: {missing}"
        assert len(drained) >= len(read_after)
        assert dev.health().errors["capture_overflow"] == 0


def test_a_full_capture_queue_counts_what_it_drops(any_harness: Harness):
    h = any_harness
    with h.device as dev:
        wait_for_sample(h)
        before = dev.health().errors["capture_overflow"]
        assert isinstance(before, int)
        dev.start_capture(capacity=2)
        seen = _distinct_reads(h, 6)  # the first may be from before the capture: 5 at least were captured
        got = dev.drain()
        lost = dev.health().errors["capture_overflow"] - before
        assert 1 <= len(got) <= 2
        assert lost >= 3, f"{lost} samples counted as dropped by a queue of 2 that was given >= 5"
        assert got[-1].stamp >= max(seen) - STAMP_TOL, "the queue kept older samples than the newest"


def test_stop_capture_keeps_nothing_and_drain_starts_it_again(any_harness: Harness):
    h = any_harness
    with h.device as dev:
        wait_for_sample(h)
        dev.start_capture()
        dev.stop_capture()
        assert not dev.capturing
        before = max(_distinct_reads(h, 2))
        assert dev.drain() == [], "samples kept while not capturing"
        assert dev.capturing  # drain() on a device not capturing starts it
        _distinct_reads(h, 3)
        got = dev.drain()
        assert got and all(s.stamp > before - STAMP_TOL for s in got), "a sample from before the capture"
    assert not dev.capturing  # close() ends the capture
