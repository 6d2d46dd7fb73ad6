"""The RealSense driver in the conformance suite, playing a synthetic recording through pyrealsense2.

Skipped (not failed) where pyrealsense2 or its libusb is missing.
"""

from __future__ import annotations

import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from harness import Harness, HarnessFactory

from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.devices import DeviceContext, DeviceError

_recording: dict[str, Path] = {}


@contextmanager
def realsense_harness():
    from dpaftg_ctrl.drivers.realsense.camera import RealsenseCamera, import_pyrealsense2
    from dpaftg_ctrl.drivers.realsense.config import RealsenseConfig
    from dpaftg_ctrl.drivers.realsense.recording import record_synthetic

    try:
        import_pyrealsense2()
    except DeviceError as exc:
        pytest.skip(str(exc))
    if "path" not in _recording:
        folder = Path(tempfile.mkdtemp(prefix="dpaftg-rs-"))
        _recording["path"] = record_synthetic(folder / "conformance.db3", 64, 48, 30, 15)
    cfg = RealsenseConfig(name="global_left", serial="000000000001", width=64, height=48, fps=30,
                          playback_file=str(_recording["path"]))
    cam = RealsenseCamera(cfg, DeviceContext(clock=WallClock()))
    try:
        yield Harness(cam, advance=time.sleep)
    finally:
        cam.close()


HARNESSES = {"camera": [HarnessFactory("realsense", realsense_harness)]}
