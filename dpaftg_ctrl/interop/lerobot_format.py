"""The LeRobot v3.0 format's constants and its readers (frames, videos), shared by the export and the import
(``dpaftg_ctrl.interop.lerobot``; docs/lerobot.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CHUNKS_SIZE", "CODEBASE_VERSION", "DATA_FILES_SIZE_IN_MB", "DATA_PATH", "DEFAULT_TASK", "DPAFTG_META",
           "EPISODES_PATH", "QUANTILES", "TASKS_PATH", "VCODECS", "VIDEO_FILES_SIZE_IN_MB", "VIDEO_PATH",
           "need", "read_frames", "read_video"]

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
DPAFTG_META = "meta/dpaftg.json"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
DEFAULT_TASK = "separate the compliant sheet from its magnet-bond fixture"
VCODECS = {"h264": ("libx264", "h264"), "av1": ("libsvtav1", "av1")}


def need(module: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise RuntimeError(f"the LeRobot format needs '{module}': pip install -e '.[lerobot]'") from exc


def read_video(path: str | Path, from_t: float = 0.0, to_t: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """Decode ``path`` with PyAV: (timestamps (N,), frames (N, H, W, 3) uint8) with from_t <= t < to_t."""
    av = need("av")
    ts: list[float] = []
    imgs: list[np.ndarray] = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            t = float(frame.pts * stream.time_base)
            if from_t - 1e-4 <= t < to_t - 1e-4:
                ts.append(t)
                imgs.append(frame.to_ndarray(format="rgb24"))
    if not imgs:
        return np.zeros(0), np.zeros((0, 0, 0, 3), np.uint8)
    return np.array(ts), np.stack(imgs)


def read_frames(root: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray], list[dict[str, Any]]]:
    """(info, frame columns as arrays sorted by ``index``, episode rows) of a LeRobot v3 dataset at ``root``."""
    pq = need("pyarrow.parquet")
    pa = need("pyarrow")
    root = Path(root)
    info = json.loads((root / "meta/info.json").read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise ValueError(f"{root}: codebase_version {version!r}; this reader handles LeRobot v3.x datasets")
    files = sorted((root / "data").glob("chunk-*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/chunk-*/file-*.parquet")
    table = pa.concat_tables([pq.read_table(f) for f in files])
    cols: dict[str, np.ndarray] = {}
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
            values = col.flatten().to_numpy(zero_copy_only=False)
            cols[name] = values.reshape(len(col), -1)
        else:
            cols[name] = col.to_numpy(zero_copy_only=False)
    order = np.argsort(cols["index"], kind="stable") if "index" in cols else np.arange(len(table))
    cols = {k: v[order] for k, v in cols.items()}
    ep_files = sorted((root / "meta/episodes").glob("chunk-*/*.parquet"))
    eps = [r for f in ep_files for r in pq.read_table(f).to_pylist()]
    eps.sort(key=lambda r: r["episode_index"])
    return info, cols, eps
