"""The RealSense driver through the real pyrealsense2 pipeline, playing recordings of librealsense's software
device (no camera needed). Skipped, with the reason, where pyrealsense2 or libusb is missing."""

from __future__ import annotations

import time

import pytest

from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.devices import DeviceContext, DeviceError
from dpaftg_ctrl.drivers.realsense.camera import RealsenseCamera, import_pyrealsense2
from dpaftg_ctrl.drivers.realsense.config import RealsenseConfig
from dpaftg_ctrl.drivers.realsense.recording import record_synthetic

try:
    import_pyrealsense2()
except DeviceError as exc:
    pytest.skip(str(exc), allow_module_level=True)

W, H, FPS, N = 64, 48, 30, 12


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return record_synthetic(tmp_path_factory.mktemp("rs") / "synthetic.db3", W, H, FPS, N, depth=True)


def make_camera(path, **kw) -> RealsenseCamera:
    cfg = RealsenseConfig(name="global_left", serial="000000000001", width=W, height=H, fps=FPS,
                          playback_file=str(path), **kw)
    return RealsenseCamera(cfg, DeviceContext(clock=WallClock()))


def collect(cam: RealsenseCamera, seconds: float) -> list:
    seen, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        f = cam.read()
        if f is not None and (not seen or seen[-1] is not f):
            seen.append(f)
        time.sleep(0.002)
    return seen


def test_playback_delivers_the_recorded_pixels_stamps_and_depth(recording):
    with make_camera(recording, depth=True, playback_repeat=False) as cam:
        frames = collect(cam, 0.8)
    assert len({f.frame_number for f in frames}) >= N // 2
    for f in frames:
        assert f.color.shape == (H, W, 3) and f.depth.shape == (H, W)
        assert f.color[0, 0, 0] == f.frame_number  # the synthetic pattern encodes its frame number
        assert f.device_stamp == pytest.approx(1.0 + f.frame_number / FPS, abs=1e-6)
        assert abs(int(f.depth[0, 0]) - (500 + f.frame_number)) <= 1  # the syncer may pair a neighbour
        assert f.intrinsics.fx == pytest.approx(0.9 * W) and f.intrinsics.cx == pytest.approx(W / 2)
    assert [f.stamp for f in frames] == sorted(f.stamp for f in frames)


def test_a_silent_stream_is_reconnected(recording):
    with make_camera(recording, playback_repeat=False, frame_timeout=0.2) as cam:
        assert collect(cam, 0.6)  # the recording ends after 0.4 s ...
        end = time.monotonic() + 5.0  # ... the driver restarts it 0.2 s later (later on a loaded machine)
        while cam.health().errors["reconnects"] < 1 and time.monotonic() < end:
            time.sleep(0.01)
        assert cam.health().errors["reconnects"] >= 1
        before = cam.read().stamp
        time.sleep(0.1)
        assert cam.read().stamp > before


def test_a_missing_camera_fails_clearly():
    cfg = RealsenseConfig(name="global_left", serial="999999999999", width=W, height=H, fps=FPS)
    cam = RealsenseCamera(cfg, DeviceContext(clock=WallClock()))
    with pytest.raises(DeviceError, match="serial 999999999999"):
        cam.connect()
    assert not cam.connected


def test_close_during_a_restart_leaves_the_pipeline_to_the_capture_thread(recording, monkeypatch):
    """close() while the capture thread is inside the SDK restarting the stream must not stop a pipeline
    from the closing thread (librealsense aborted the process so); the capture thread stops what it made."""
    import threading

    from dpaftg_ctrl.drivers.realsense import camera as camera_module

    monkeypatch.setattr(camera_module, "CLOSE_TIMEOUT_S", 0.2)
    cam = make_camera(recording, playback_repeat=False, frame_timeout=0.2)
    main = threading.current_thread()
    entered, release = threading.Event(), threading.Event()
    stops: list[str] = []

    class SlowPipeline:  # what the SDK hands back once the restart returns
        def stop(self) -> None:
            stops.append(threading.current_thread().name)

    real_start = cam._start_pipeline

    def start():
        if threading.current_thread() is main:
            return real_start()
        entered.set()  # the recording ended: the capture thread restarts the stream ...
        release.wait(10)  # ... and stays in the "SDK" past close()'s wait
        return SlowPipeline()

    cam._start_pipeline = start
    with cam:
        assert entered.wait(10)
    assert not cam.connected and stops == []  # close() returned without touching the restart's pipeline
    release.set()
    deadline = time.monotonic() + 10
    while not stops and time.monotonic() < deadline:
        time.sleep(0.01)
    assert stops == ["realsense-global_left"]  # the capture thread stopped what it had just made
