"""RealSense layers below pyrealsense2 (run everywhere): frame conversion, time stamps, reconnection, config."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from dpaftg_ctrl.drivers.realsense.config import RealsenseConfig
from dpaftg_ctrl.drivers.realsense.frames import (
    SYNC_MODES,
    ReconnectPolicy,
    device_seconds,
    global_latency,
    make_frame,
)
from dpaftg_ctrl.drivers.realsense.recording import synthetic_color, synthetic_depth
from dpaftg_ctrl.types import Intrinsics

INTR = Intrinsics(64, 48, 57.6, 57.6, 32, 24)


def test_frames_own_read_only_copies_of_the_sdk_buffers():
    buf = synthetic_color(3, 64, 48)
    depth = synthetic_depth(3, 64, 48)
    frame = make_frame(buf, INTR, 12.5, depth=depth, timestamp_ms=1500.0, frame_number=3)
    buf[:] = 0  # the SDK recycles its buffer
    depth[:] = 0
    assert frame.color[0, 0, 0] == 3 and frame.color[5, 10, 0] == (10 + 12) % 256
    assert frame.depth[0, 0] == 503
    assert not frame.color.flags.writeable and not frame.depth.flags.writeable
    assert (frame.stamp, frame.device_stamp, frame.frame_number) == (12.5, 1.5, 3)


@pytest.mark.parametrize("color, depth, match", [
    (np.zeros((48, 64), np.uint8), None, "RGB"),
    (np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32), "uint16"),
    (np.zeros((24, 64, 3), np.uint8), None, "intrinsics"),
])
def test_bad_buffers_are_refused(color, depth, match):
    with pytest.raises(ValueError, match=match):
        make_frame(color, INTR, 0.0, depth=depth)


def test_time_stamps():
    assert device_seconds(1234.5) == pytest.approx(1.2345)
    assert device_seconds(0.0) is None and device_seconds(float("nan")) is None
    assert global_latency(1_700_000_000_000.0, 1_700_000_000.025, True) == pytest.approx(0.025, abs=1e-5)
    assert global_latency(1_700_000_000_000.0, 1_700_000_000.025, False) is None  # hardware clock: other clock


def test_reconnect_policy_times_out_then_backs_off():
    p = ReconnectPolicy(frame_timeout=1.0, backoff_start=0.5, backoff_max=2.0)
    p.started(10.0)
    assert not p.due(10.9)
    p.frame(10.9)
    assert not p.due(11.8) and p.due(12.0)
    assert [p.failed(12.0 + k) for k in range(4)] == [0.5, 1.0, 2.0, 2.0]
    assert not p.due(16.9) and p.due(17.0)  # the last try failed at 15.0, 2.0 s back-off
    p.started(17.1)
    assert not p.due(17.2) and p.failures == 0


def test_config_refuses_sync_on_a_d405_and_maps_sync_roles():
    with pytest.raises(ValidationError, match="D405"):
        RealsenseConfig(name="w", serial="123", product="D405", sync_mode="slave")
    assert RealsenseConfig(name="g", serial="123", sync_mode="master").sync_mode == "master"
    assert SYNC_MODES == {"default": 0, "master": 1, "slave": 2}
