"""Intel RealSense D4xx camera by serial (pyrealsense2), behind the Camera interface.

One capture thread per camera waits on its own pipeline, copies colour (RGB8) and, when configured, depth
(Z16, aligned to colour) into a :class:`Frame` stamped with the host receive time on the cell clock and
the device time stamp (global time domain: the camera's clock mapped onto the host's), published as the
newest frame and, while a recorder captures, into the sample queue (``drain()``). D415s are set to
their hardware sync role (master / slave). When no frame arrives for ``frame_timeout`` the pipeline is
restarted, with a doubling back-off while the camera stays away. pyrealsense2 is imported only here, at
connect time; a ``playback_file`` (a recording made by librealsense's recorder) replaces the device.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from typing import Any

from dpaftg_ctrl.devices import Camera, DeviceContext, DeviceError, LatestSample
from dpaftg_ctrl.timing import StreamMeter
from dpaftg_ctrl.types import Frame, Intrinsics

from .config import RealsenseConfig
from .frames import SYNC_MODES, ReconnectPolicy, global_latency, make_frame

__all__ = ["RealsenseCamera", "import_pyrealsense2"]

COUNTERS = ("frames", "timeouts", "incomplete", "bad_frames", "reconnects", "reconnect_failures")
WAIT_MS = 100
CLOSE_TIMEOUT_S = 10.0  # how long close() waits for the capture thread to stop its pipeline

log = logging.getLogger(__name__)


def import_pyrealsense2() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise DeviceError(f"pyrealsense2 is not usable: {exc} (pip install 'dpaftg[realsense]'; it needs the "
                          f"system's libusb-1.0-0)") from exc
    return rs


class RealsenseCamera(Camera):
    def __init__(self, config: RealsenseConfig, context: DeviceContext) -> None:
        super().__init__(config.name, context.clock, config.width, config.height)
        self.config = config
        for name in COUNTERS:
            self.errors.inc(name, 0)
        self._latest: LatestSample[Frame] = LatestSample()
        self._meter = StreamMeter(window=300)
        self._policy = ReconnectPolicy(config.frame_timeout, backoff_max=config.reconnect_backoff_max)
        self._rs: Any = None
        self._pipeline: Any = None
        self._align: Any = None
        self._intrinsics: Intrinsics | None = None
        self._device_info: dict[str, str] = {}
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._reconnecting = False

    # -- lifecycle ----------------------------------------------------------------------------------
    def _open(self) -> None:
        self._rs = import_pyrealsense2()
        self._latest.clear()
        self._meter.reset()
        self._stop_event = threading.Event()  # a capture thread left behind by the last close keeps its own
        self._reconnecting = False
        self._pipeline = self._start_pipeline()
        self._policy.started(self.clock.now())
        self._thread = threading.Thread(target=self._capture_loop, args=(self._stop_event,),
                                        name=f"realsense-{self.name}", daemon=True)
        self._thread.start()

    def _close(self) -> None:
        """The capture thread owns the pipeline once it runs: it stops it on its way out. Stopping it from
        here while that thread is inside the SDK (a restart under way, say) aborted the process in
        librealsense; a thread still in the SDK after CLOSE_TIMEOUT_S is left to stop it when it returns."""
        self._stop_event.set()
        thread, self._thread = self._thread, None
        if thread is None:
            self._stop_pipeline()
            return
        thread.join(timeout=CLOSE_TIMEOUT_S)
        if thread.is_alive():
            log.warning("camera '%s': the capture thread is still inside pyrealsense2 after %.0f s; it stops the "
                        "pipeline when it returns", self.name, CLOSE_TIMEOUT_S)

    def _start_pipeline(self) -> Any:
        rs, cfg = self._rs, self.config
        pipeline, rs_config = rs.pipeline(), rs.config()
        if cfg.playback_file:
            rs_config.enable_device_from_file(cfg.playback_file, repeat_playback=cfg.playback_repeat)
        else:
            self._require_connected_serial()
            rs_config.enable_device(cfg.serial)
        rs_config.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, int(cfg.fps))
        if cfg.depth:
            rs_config.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, int(cfg.fps))
        source = cfg.playback_file or f"serial {cfg.serial}"
        try:
            profile = pipeline.start(rs_config)
        except RuntimeError as exc:
            raise DeviceError(f"camera '{self.name}': cannot start {cfg.product} ({source}) at {cfg.width}x"
                              f"{cfg.height}@{cfg.fps:g}: {exc}") from exc
        try:
            device = profile.get_device()
            depth_scale = 0.001
            if not cfg.playback_file:
                depth_scale = self._configure_sensors(device)
            self._device_info = {key: device.get_info(getattr(rs.camera_info, key))
                                 for key in ("name", "serial_number", "firmware_version")
                                 if device.supports(getattr(rs.camera_info, key))}
            intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
            self._intrinsics = Intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy, depth_scale)
        except (RuntimeError, ValueError) as exc:
            with contextlib.suppress(RuntimeError):
                pipeline.stop()
            raise DeviceError(f"camera '{self.name}': {source}: {exc}") from exc
        self._align = rs.align(rs.stream.color) if cfg.depth else None
        return pipeline

    def _require_connected_serial(self) -> None:
        """Fail at once, listing what is there, rather than in the SDK's long wait for a missing device."""
        rs = self._rs
        try:
            serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        except RuntimeError as exc:
            raise DeviceError(f"camera '{self.name}': cannot list RealSense devices: {exc}") from exc
        if self.config.serial not in serials:
            raise DeviceError(f"camera '{self.name}': no {self.config.product} with serial {self.config.serial} "
                              f"connected (connected: {serials or 'none'}; USB 3 cable, udev rules?)")

    def _configure_sensors(self, device: Any) -> float:
        """Global time on every sensor, the sync role on the depth sensor; returns the depth scale (m)."""
        rs, cfg = self._rs, self.config
        depth_scale = 0.001
        for sensor in device.query_sensors():
            if cfg.global_time and sensor.supports(rs.option.global_time_enabled):
                sensor.set_option(rs.option.global_time_enabled, 1.0)
            if sensor.is_depth_sensor():
                depth_scale = sensor.as_depth_sensor().get_depth_scale()
                if cfg.sync_mode != "default":
                    if not sensor.supports(rs.option.inter_cam_sync_mode):
                        raise ValueError(f"{cfg.product} {cfg.serial} does not support hardware sync")
                    sensor.set_option(rs.option.inter_cam_sync_mode, float(SYNC_MODES[cfg.sync_mode]))
        return depth_scale

    def _stop_pipeline(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            with contextlib.suppress(RuntimeError):
                pipeline.stop()

    # -- capture thread -------------------------------------------------------------------------------
    def _capture_loop(self, stop: threading.Event) -> None:
        rs = self._rs
        pipeline = None
        try:
            while not stop.is_set():
                pipeline = self._pipeline
                now = self.clock.now()
                if pipeline is None or self._policy.due(now):
                    self._reconnect(now, stop)
                    continue
                try:
                    ok, frames = pipeline.try_wait_for_frames(WAIT_MS)
                except RuntimeError:
                    ok, frames = False, None
                if not ok:
                    self.errors.inc("timeouts")
                    continue
                self._handle(rs, frames)
        finally:
            if stop is self._stop_event:  # not a thread left behind by an earlier close: the pipeline is ours
                self._stop_pipeline()
            elif pipeline is not None and pipeline is not self._pipeline:  # left behind: stop only our own
                with contextlib.suppress(RuntimeError):
                    pipeline.stop()

    def _handle(self, rs: Any, frames: Any) -> None:
        host_unix = time.time()
        now = self.clock.now()
        try:
            if self._align is not None:
                frames = self._align.process(frames)
            color = frames.get_color_frame()
            depth = frames.get_depth_frame() if self.config.depth else None
            if not color or (self.config.depth and not depth):
                self.errors.inc("incomplete")
                return
            import numpy as np

            ts = color.get_timestamp()
            is_global = color.get_frame_timestamp_domain() == rs.timestamp_domain.global_time
            frame = make_frame(np.asanyarray(color.get_data()), self._intrinsics, now,
                               depth=None if depth is None else np.asanyarray(depth.get_data()),
                               timestamp_ms=ts, frame_number=color.get_frame_number())
        except (RuntimeError, ValueError):
            self.errors.inc("bad_frames")
            return
        latency = None if self.config.playback_file else global_latency(ts, host_unix, is_global)
        self._latest.put(frame)
        self.samples.put(frame)  # every frame, for a recorder (drain)
        self.errors.inc("frames")
        self._meter.record(now, latency)
        self._policy.frame(now)

    def _reconnect(self, now: float, stop: threading.Event) -> None:
        if stop.is_set():  # closed meanwhile: the pipeline may already be a later connection's
            return
        self._reconnecting = True
        self._stop_pipeline()
        try:
            pipeline = self._start_pipeline()
        except DeviceError:
            self.errors.inc("reconnect_failures")
            wait = self._policy.failed(now)
            stop.wait(wait)
            return
        if stop.is_set():  # closed while starting: this pipeline was never handed out
            with contextlib.suppress(RuntimeError):
                pipeline.stop()
            return
        self._pipeline = pipeline
        self.errors.inc("reconnects")
        self._policy.started(self.clock.now())
        self._reconnecting = False

    # -- Camera ---------------------------------------------------------------------------------------
    def _read(self) -> Frame | None:
        return self._latest.get()

    def _latest_stamp(self) -> float | None:
        frame = self._latest.get()
        return None if frame is None else frame.stamp

    def _state(self) -> str:
        if not self.connected:
            return "closed"
        if self._reconnecting:
            return "reconnecting"
        frame = self._latest.get()
        if frame is None:
            return "waiting"
        if self.clock.now() - frame.stamp > self.config.frame_timeout:
            return "stale"
        return "streaming"

    def _detail(self) -> dict[str, Any]:
        detail: dict[str, Any] = dict(self._meter.summary())
        detail.update(serial=self.config.serial, product=self.config.product, sync_mode=self.config.sync_mode,
                      playback=self.config.playback_file, device=dict(self._device_info))
        return detail
