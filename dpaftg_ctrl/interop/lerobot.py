"""Episode stores to and from the LeRobot dataset format, v3.0 (docs/lerobot.md).

Written from the format's published description (huggingface/lerobot, ``CODEBASE_VERSION = "v3.0"``) with
pyarrow and PyAV (the ``lerobot`` extra); the ``lerobot`` package itself is not needed (it pins a torch this
project cannot share an environment with). Layout::

    meta/info.json                  codebase_version, fps, features (dtype, shape, names), totals, path templates
    meta/stats.json                 per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
    meta/tasks.parquet              task strings (the pandas index "task") -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, frame range, file indices,
                                    video time range per camera, per-episode stats
    data/chunk-000/file-000.parquet one row per control tick (the frames)
    videos/observation.images.<camera>/chunk-000/file-000.mp4   all episodes, one after the other
    meta/dpaftg.json                what LeRobot has no field for (native-rate camera stamps, episode attrs)

Frames are the control stream's ticks (60 Hz). The multi-rate parts: ``observation.wrench`` is each sensor's
sample the control loop used; ``observation.wrench_native`` holds every native-rate sample of the tick (up to
``K`` per sensor, the rest repeated from the last one; ``dpaftg.wrench_native_count`` says how many are real
and ``dpaftg.wrench_native_t`` their stamps). Cameras at the planner rate are held at each tick for the video
(LeRobot needs one image per frame); ``meta/dpaftg.json`` keeps the ticks at which a new image arrived, so that
``import`` restores the camera streams at their own rate.

The code: ``lerobot_format`` (constants, readers), ``lerobot_export``, ``lerobot_import``; this module is their
public face.
"""

from __future__ import annotations

from dpaftg_ctrl.interop.lerobot_export import ExportReport, export_lerobot
from dpaftg_ctrl.interop.lerobot_format import CODEBASE_VERSION, read_frames, read_video
from dpaftg_ctrl.interop.lerobot_import import import_lerobot

__all__ = ["CODEBASE_VERSION", "ExportReport", "export_lerobot", "import_lerobot", "read_frames", "read_video"]
