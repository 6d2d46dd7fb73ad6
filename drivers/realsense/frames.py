"""The layers of the RealSense driver below pyrealsense2: frame conversion, time stamps, reconnection.

Pure functions and small state machines over numpy arrays, so that they are tested everywhere, with or
without the SDK and a camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dpaftg_ctrl.types import Frame, Intrinsics

__all__ = ["SYNC_MODES", "ReconnectPolicy", "device_seconds", "global_latency", "make_frame"]

# RS2_OPTION_INTER_CAM_SYNC_MODE values of the D400 series
SYNC_MODES = {"default": 0, "master": 1, "slave": 2}


def device_seconds(timestamp_ms: float) -> float | None:
    """librealsense time stamps are milliseconds; None when the device gave none (0 or not finite)."""
    if not math.isfinite(timestamp_ms) or timestamp_ms <= 0:
        return None
    return timestamp_ms / 1000.0


def global_latency(timestamp_ms: float, host_unix_s: float, domain_is_global: bool) -> float | None:
    """Capture-to-receive latency (s) where the time stamp is in the host's clock (global time domain).

    Hardware-clock and system-time stamps of other domains are on other clocks: no latency from them.
    """
    if not domain_is_global or not math.isfinite(timestamp_ms) or timestamp_ms <= 0:
        return None
    return host_unix_s - timestamp_ms / 1000.0


def make_frame(color: np.ndarray, intrinsics: Intrinsics, stamp: float, *, depth: np.ndarray | None = None,
               timestamp_ms: float = 0.0, frame_number: int = -1) -> Frame:
    """A :class:`Frame` owning copies of the SDK's buffers (librealsense recycles them), made read-only."""
    color = np.array(color, dtype=np.uint8, copy=True)
    if color.ndim != 3 or color.shape[2] != 3:
        raise ValueError(f"colour frame of shape {color.shape}: expected (H, W, 3) RGB")
    color.flags.writeable = False
    if depth is not None:
        depth = np.array(depth, copy=True)
        if depth.dtype != np.uint16:
            raise ValueError(f"depth frame of dtype {depth.dtype}: expected uint16 (z16)")
        depth.flags.writeable = False
    return Frame(stamp, color, intrinsics, depth, device_seconds(timestamp_ms), int(frame_number))


@dataclass
class ReconnectPolicy:
    """When a silent camera is reconnected, and how long to wait between failed tries (doubling, capped)."""

    frame_timeout: float
    backoff_start: float = 0.5
    backoff_max: float = 5.0

    def __post_init__(self) -> None:
        self.last_frame: float | None = None
        self.next_try: float | None = None
        self.failures = 0

    def started(self, now: float) -> None:
        """The stream (re)started: the timeout counts from now."""
        self.last_frame = now
        self.next_try = None
        self.failures = 0

    def frame(self, now: float) -> None:
        self.last_frame = now
        self.failures = 0

    def due(self, now: float) -> bool:
        """True when a reconnection should be tried now."""
        if self.next_try is not None:
            return now >= self.next_try
        return self.last_frame is not None and now - self.last_frame > self.frame_timeout

    def failed(self, now: float) -> float:
        """A reconnection try failed: schedule the next one; returns the wait (s)."""
        wait = min(self.backoff_max, self.backoff_start * 2 ** self.failures)
        self.failures += 1
        self.next_try = now + wait
        return wait
