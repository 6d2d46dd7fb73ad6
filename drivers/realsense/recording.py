"""Synthetic RealSense recordings made with librealsense's own software device and recorder.

A virtual camera for tests and ``dpaftg check-hw --emulate``: the frames (a moving gradient whose first pixel
encodes the frame number) go through ``rs.software_device`` into ``rs.recorder``, and the driver plays the
file back through the real pyrealsense2 pipeline. librealsense 2.59's recorder insists on a ``.db3`` name.
Frames are fed at the stream's rate, because playback replays the recorder's arrival times.
"""

from __future__ import annotations

import contextlib
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from .camera import import_pyrealsense2

__all__ = ["emulate_device", "record_synthetic", "synthetic_color", "synthetic_depth"]


def synthetic_color(i: int, width: int, height: int) -> np.ndarray:
    x = np.arange(width, dtype=np.uint16)[None, :]
    y = np.arange(height, dtype=np.uint16)[:, None]
    img = np.empty((height, width, 3), np.uint8)
    img[..., 0] = (x + 4 * i) % 256
    img[..., 1] = (y + 2 * i) % 256
    img[..., 2] = 128
    img[0, 0] = (i % 256, (i // 256) % 256, 0)
    return img


def synthetic_depth(i: int, width: int, height: int) -> np.ndarray:
    return np.full((height, width), 500 + i, np.uint16)


def record_synthetic(path: str | Path, width: int, height: int, fps: float, frames: int, *, depth: bool = False,
                     start_ms: float = 1_000.0) -> Path:
    """Write ``frames`` frames of colour (and depth) at ``fps`` to ``path`` (.db3); returns the path."""
    rs = import_pyrealsense2()
    path = Path(path)
    if path.suffix != ".db3":
        raise ValueError(f"{path}: librealsense's recorder needs a .db3 file name")
    intr = rs.intrinsics()
    intr.width, intr.height = width, height
    intr.fx = intr.fy = 0.9 * width
    intr.ppx, intr.ppy = width / 2, height / 2
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5
    device = rs.software_device()
    streams = [("Color", rs.stream.color, rs.format.rgb8, 3)] + ([("Depth", rs.stream.depth, rs.format.z16, 2)]
                                                                  if depth else [])
    sensors = []
    for uid, (name, kind, fmt, bpp) in enumerate(streams):
        sensor = device.add_sensor(name)
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height = kind, 0, uid, width, height
        vs.fps, vs.bpp, vs.fmt, vs.intrinsics = int(fps), bpp, fmt, intr
        profile = sensor.add_video_stream(vs)
        if kind == rs.stream.depth:
            sensor.add_read_only_option(rs.option.depth_units, 0.001)
        sensors.append((sensor, profile.as_video_stream_profile(), bpp))
    recorder = rs.recorder(str(path), device)
    queues = []
    for sensor, profile, _ in sensors:
        queues.append(rs.frame_queue(frames + 1))
        sensor.open(profile)
        sensor.start(queues[-1])
    period = 1.0 / fps
    t0 = time.perf_counter()
    for i in range(frames):
        for sensor, profile, bpp in sensors:
            pixels = synthetic_color(i, width, height) if bpp == 3 else synthetic_depth(i, width, height)
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = pixels, width * bpp, bpp
            f.timestamp, f.domain, f.frame_number = start_ms + i * 1000.0 * period, rs.timestamp_domain.global_time, i
            f.profile = profile
            sensor.on_video_frame(f)
        time.sleep(max(0.0, t0 + (i + 1) * period - time.perf_counter()))
    for sensor, _, _ in sensors:
        sensor.stop()
        sensor.close()
    del recorder, sensors, device  # the recorder writes the file out when released
    return path


CLIP_S = 2.0  # the emulated camera's clip: a loop of N frames plays at fps x N / (N - 1) (+1.7 % at 2 s)


def emulate_device(config: Any, stack: contextlib.ExitStack, workdir: Path) -> Any:
    """Record a synthetic clip at ``config``'s size and rate (once per size, rate and depth in ``workdir``),
    copy it for this camera, and return the config playing the copy in a loop. Each camera plays a file of its
    own: several playback pipelines on one file, stopped while the others read it, once aborted the process
    inside librealsense."""
    frames = max(10, round(config.fps * CLIP_S))
    depth = "_depth" if config.depth else ""
    stem = f"synthetic_{config.width}x{config.height}_{config.fps:g}fps{depth}"
    clip = Path(workdir) / f"{stem}.db3"
    if not clip.is_file():
        record_synthetic(clip, config.width, config.height, config.fps, frames, depth=config.depth)
    path = Path(workdir) / f"{stem}_{config.name}.db3"
    if not path.is_file():
        shutil.copyfile(clip, path)
    return config.model_copy(update={"playback_file": str(path), "playback_repeat": True})
