"""Episode stores to a LeRobot v3.0 dataset (``dpaftg export lerobot``; the layout is described in
``dpaftg_ctrl.interop.lerobot`` and docs/lerobot.md)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.interop.lerobot_format import (
    CHUNKS_SIZE,
    CODEBASE_VERSION,
    DATA_FILES_SIZE_IN_MB,
    DATA_PATH,
    DEFAULT_TASK,
    DPAFTG_META,
    EPISODES_PATH,
    QUANTILES,
    TASKS_PATH,
    VCODECS,
    VIDEO_FILES_SIZE_IN_MB,
    VIDEO_PATH,
    need,
)

__all__ = ["ExportReport", "export_lerobot"]


@dataclass
class ExportReport:
    out: Path
    episodes: int = 0
    frames: int = 0
    videos: dict[str, int] = field(default_factory=dict)  # camera -> frames encoded
    native_samples_per_tick: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), "codebase_version": CODEBASE_VERSION, "episodes": self.episodes,
                "frames": self.frames, "videos": self.videos,
                "native_samples_per_tick": self.native_samples_per_tick}


# -- the episodes' layout -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Layout:
    robots: tuple[str, ...]
    dofs: tuple[int, ...]
    sensors: tuple[str, ...]
    grippers: tuple[str, ...]
    cameras: tuple[str, ...]
    fps: int
    planner_hz: float

    @property
    def joints(self) -> int:
        return int(sum(self.dofs))

    def joint_names(self, kind: str) -> list[str]:
        return [f"{r}.{kind}{j}" for r, d in zip(self.robots, self.dofs, strict=True) for j in range(d)]


def _layout(attrs: Mapping[str, Any], streams: Sequence[str]) -> _Layout:
    for key in ("robot_order", "dofs", "control_hz"):
        if key not in attrs:
            raise ValueError(f"episode attrs lack '{key}' (not recorded by the dpaftg runtime?)")
    fps = float(attrs["control_hz"])
    if abs(fps - round(fps)) > 1e-9:
        raise ValueError(f"LeRobot datasets need an integer fps; the control rate is {fps} Hz")
    cams = attrs.get("camera_order") or sorted(s.split("/", 1)[1] for s in streams if s.startswith("camera/"))
    grippers = attrs.get("gripper_order")
    if grippers is None:
        grippers = sorted(s.split("/", 1)[1] for s in streams if s.startswith("gripper/"))
    return _Layout(tuple(attrs["robot_order"]), tuple(int(d) for d in attrs["dofs"]),
                   tuple(attrs.get("force_sensor_order", ())), tuple(grippers),
                   tuple(c for c in cams if f"camera/{c}" in streams), round(fps),
                   float(attrs.get("planner_hz", 0.0)))


def _hold_index(src_t: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """For each tick, the index of the newest source sample at or before it (the first one before any)."""
    idx = np.searchsorted(src_t, ticks + 1e-9, side="right") - 1
    return np.clip(idx, 0, max(len(src_t) - 1, 0))


def _native_per_tick(ws: Mapping[str, np.ndarray], ticks: np.ndarray) -> list[np.ndarray]:
    """Per tick, the indices of the native samples with stamp in (previous tick, this tick]; samples before the
    first tick go to the first, after the last to the last."""
    t = np.asarray(ws["t"], dtype=np.float64)
    bins = np.searchsorted(ticks, t - 1e-9, side="left")  # sample at t goes to the first tick >= t
    bins = np.clip(bins, 0, len(ticks) - 1)
    order = np.argsort(bins, kind="stable")
    splits = np.searchsorted(bins[order], np.arange(1, len(ticks)))
    return np.split(order, splits)


# -- statistics ------------------------------------------------------------------------------------------------
def _stats(x: np.ndarray) -> dict[str, list[Any]]:
    """LeRobot's per-feature statistics over axis 0 (frames)."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    out: dict[str, Any] = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0),
                           "count": np.array([len(x)])}
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0)
    return {k: np.asarray(v).tolist() for k, v in out.items()}


def _image_stats(frames: np.ndarray, max_frames: int = 200) -> dict[str, list[Any]]:
    """Per channel, pixels scaled to [0, 1], shaped (3, 1, 1) like LeRobot's (channel-first)."""
    step = max(1, len(frames) // max_frames)
    px = frames[::step].reshape(-1, 3).astype(np.float64) / 255.0
    out: dict[str, Any] = {"min": px.min(0), "max": px.max(0), "mean": px.mean(0), "std": px.std(0)}
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(px, q, axis=0)
    res = {k: np.asarray(v).reshape(3, 1, 1).tolist() for k, v in out.items()}
    res["count"] = [len(frames)]
    return res


def _merge_stats(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Dataset stats from episode stats (count-weighted mean and variance; quantiles count-weighted)."""
    counts = np.array([p["count"][0] for p in parts], dtype=np.float64)
    w = counts / counts.sum()
    means = np.array([p["mean"] for p in parts], dtype=np.float64)
    stds = np.array([p["std"] for p in parts], dtype=np.float64)
    shape = (-1,) + (1,) * (means.ndim - 1)
    mean = (means * w.reshape(shape)).sum(0)
    var = ((stds**2 + (means - mean) ** 2) * w.reshape(shape)).sum(0)
    out: dict[str, Any] = {"min": np.min([p["min"] for p in parts], axis=0).tolist(),
                           "max": np.max([p["max"] for p in parts], axis=0).tolist(),
                           "mean": mean.tolist(), "std": np.sqrt(var).tolist(), "count": [int(counts.sum())]}
    for q in QUANTILES:
        key = f"q{round(q * 100):02d}"
        out[key] = (np.array([p[key] for p in parts]) * w.reshape(shape)).sum(0).tolist()
    return out


# -- video -----------------------------------------------------------------------------------------------------
def _encode(path: Path, frames: Sequence[np.ndarray], fps: int, vcodec: str, crf: int) -> dict[str, Any]:
    av = need("av")
    encoder, codec_name = VCODECS[vcodec]
    h, w = frames[0].shape[:2]
    pix_fmt = "yuv420p" if h % 2 == 0 and w % 2 == 0 else "yuv444p"
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(encoder, rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, pix_fmt
        # a key frame every 2 frames, as LeRobot writes them (fast random access for its frame queries)
        stream.options = {"g": "2", "crf": str(crf)}
        if encoder == "libx264":
            stream.options["preset"] = "veryfast"
        for img in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return {"video.height": h, "video.width": w, "video.codec": codec_name, "video.pix_fmt": pix_fmt,
            "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}




# -- export ----------------------------------------------------------------------------------------------------
def _feature(dtype: str, shape: Sequence[int], names: Any) -> dict[str, Any]:
    return {"dtype": dtype, "shape": list(shape), "names": names}


def export_lerobot(store_path: str | Path, out: str | Path, *, task: str | None = None, vcodec: str = "h264",
                   crf: int = 18, robot_type: str = "kuka_iiwa7_bimanual", overwrite: bool = False) -> ExportReport:
    """Write every complete episode of the store at ``store_path`` as a LeRobot v3.0 dataset in ``out``."""
    pa = need("pyarrow")
    pq = need("pyarrow.parquet")
    from dpaftg_ctrl.recording import EpisodeStore

    if vcodec not in VCODECS:
        raise ValueError(f"vcodec must be one of {sorted(VCODECS)}, got '{vcodec}'")
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (pass overwrite=True / --overwrite)")
    store = EpisodeStore(store_path, mode="r")
    names = store.episodes()
    if not names:
        raise ValueError(f"no complete episodes in {store_path}")
    episodes = [store.read(n) for n in names]
    layout = _layout(episodes[0].attrs, episodes[0].streams)
    for ep in episodes[1:]:
        other = _layout(ep.attrs, ep.streams)
        if other != layout:
            raise ValueError(f"episode {ep.name}: layout {other} differs from the first episode's {layout}")
    fps = layout.fps
    task_text = task or DEFAULT_TASK

    # the number of native wrench samples per tick: the most any tick of any episode holds
    k_native = 0
    native_groups: list[dict[str, list[np.ndarray]]] = []
    for ep in episodes:
        ticks = np.asarray(ep.field("control", "t"), dtype=np.float64)
        groups = {}
        for s in layout.sensors:
            if f"wrench/{s}" in ep.streams:
                groups[s] = _native_per_tick(ep[f"wrench/{s}"], ticks)
                k_native = max(k_native, *(len(g) for g in groups[s]))
        native_groups.append(groups)
    has_native = k_native > 0 and all(len(g) == len(layout.sensors) for g in native_groups)
    has_gripper_stream = all(all(f"gripper/{g}" in ep.streams for g in layout.grippers) for ep in episodes)

    features: dict[str, dict[str, Any]] = {
        "observation.state": _feature("float32", [2 * layout.joints + len(layout.grippers)],
                                      layout.joint_names("q") + layout.joint_names("qd")
                                      + [f"{g}.width" for g in layout.grippers]),
        "observation.wrench": _feature("float32", [6 * len(layout.sensors)],
                                       [f"{s}.{c}" for s in layout.sensors
                                        for c in ("fx", "fy", "fz", "tx", "ty", "tz")]),
        "action": _feature("float32", [layout.joints + len(layout.grippers)],
                           layout.joint_names("qd_cmd") + [f"{g}.width_cmd" for g in layout.grippers]),
        "dpaftg.nominal_action": _feature("float32", [layout.joints], layout.joint_names("qd_nominal")),
        "dpaftg.t": _feature("float64", [1], None),
        "dpaftg.phase": _feature("int64", [1], None),
        "dpaftg.skill": _feature("int64", [1], None),
    }
    if has_native:
        n_s = len(layout.sensors)
        features["observation.wrench_native"] = _feature(
            "float32", [n_s * k_native * 6],
            [f"{s}.{k}.{c}" for s in layout.sensors for k in range(k_native)
             for c in ("fx", "fy", "fz", "tx", "ty", "tz")])
        features["dpaftg.wrench_native_t"] = _feature("float64", [n_s * k_native],
                                                      [f"{s}.{k}.t" for s in layout.sensors for k in range(k_native)])
        features["dpaftg.wrench_native_count"] = _feature("int64", [n_s], [f"{s}.count" for s in layout.sensors])
    if has_gripper_stream and layout.grippers:
        features["dpaftg.gripper_force"] = _feature("float32", [len(layout.grippers)],
                                                    [f"{g}.force" for g in layout.grippers])
        features["dpaftg.gripper_grasped"] = _feature("bool", [len(layout.grippers)],
                                                      [f"{g}.grasped" for g in layout.grippers])

    columns: dict[str, list[np.ndarray]] = {k: [] for k in features}
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        columns[k] = []
    video_frames: dict[str, list[np.ndarray]] = {c: [] for c in layout.cameras}
    ep_rows: list[dict[str, Any]] = []
    ep_stats: list[dict[str, dict[str, Any]]] = []
    meta_eps: list[dict[str, Any]] = []
    offset = 0
    for ei, (ep, groups) in enumerate(zip(episodes, native_groups, strict=True)):
        ctrl = ep["control"]
        ticks = np.asarray(ctrl["t"], dtype=np.float64)
        n = len(ticks)
        cols: dict[str, np.ndarray] = {}
        q = np.asarray(ctrl["q"], np.float64).reshape(n, -1)
        qd = np.asarray(ctrl["qd"], np.float64).reshape(n, -1)
        widths, forces, grasped = [], [], []
        for gi, g in enumerate(layout.grippers):
            if has_gripper_stream:
                gs = ep[f"gripper/{g}"]
                idx = _hold_index(np.asarray(gs["t"], np.float64), ticks)
                widths.append(np.asarray(gs["width"], np.float64)[idx])
                forces.append(np.asarray(gs["force"], np.float64)[idx])
                grasped.append(np.asarray(gs["grasped"], bool)[idx])
            else:
                widths.append(np.asarray(ctrl["gripper_cmd"], np.float64).reshape(n, -1)[:, gi])
        width = np.stack(widths, 1) if widths else np.zeros((n, 0))
        cols["observation.state"] = np.concatenate([q, qd, width], 1)
        cols["observation.wrench"] = np.asarray(ctrl["wrench"], np.float64).reshape(n, -1)
        gcmd = np.asarray(ctrl["gripper_cmd"], np.float64).reshape(n, -1)
        cols["action"] = np.concatenate([np.asarray(ctrl["command"], np.float64).reshape(n, -1), gcmd], 1)
        cols["dpaftg.nominal_action"] = np.asarray(ctrl["action"], np.float64).reshape(n, -1)
        cols["dpaftg.t"] = ticks
        cols["dpaftg.phase"] = np.asarray(ctrl.get("phase", np.full(n, -1)), np.int64)
        cols["dpaftg.skill"] = np.asarray(ctrl.get("skill", np.full(n, -1)), np.int64)
        if has_native:
            vals = np.zeros((n, len(layout.sensors), k_native, 6))
            stamps = np.zeros((n, len(layout.sensors), k_native))
            count = np.zeros((n, len(layout.sensors)), np.int64)
            for si, s in enumerate(layout.sensors):
                ws = ep[f"wrench/{s}"]
                wv = np.concatenate([np.asarray(ws["force"], np.float64).reshape(-1, 3),
                                     np.asarray(ws["torque"], np.float64).reshape(-1, 3)], 1)
                wt = np.asarray(ws["t"], np.float64)
                for i, g in enumerate(groups[s]):
                    count[i, si] = len(g)
                    if len(g):
                        vals[i, si, : len(g)] = wv[g]
                        stamps[i, si, : len(g)] = wt[g]
                        vals[i, si, len(g):] = wv[g[-1]]
                        stamps[i, si, len(g):] = wt[g[-1]]
                    elif i > 0:  # no new sample in this tick: repeat the previous tick's last
                        last = max(int(count[i - 1, si]) - 1, 0)
                        vals[i, si] = vals[i - 1, si, last]
                        stamps[i, si] = stamps[i - 1, si, last]
            cols["observation.wrench_native"] = vals.reshape(n, -1)
            cols["dpaftg.wrench_native_t"] = stamps.reshape(n, -1)
            cols["dpaftg.wrench_native_count"] = count
        if "dpaftg.gripper_force" in features:
            cols["dpaftg.gripper_force"] = np.stack(forces, 1)
            cols["dpaftg.gripper_grasped"] = np.stack(grasped, 1)
        for key, arr in cols.items():
            if not np.all(np.isfinite(arr.astype(np.float64))):
                raise ValueError(f"episode {ep.name}: {key} contains NaN or inf")
            columns[key].append(arr)
        frame_index = np.arange(n, dtype=np.int64)
        columns["timestamp"].append((frame_index / fps).astype(np.float32))
        columns["frame_index"].append(frame_index)
        columns["episode_index"].append(np.full(n, ei, np.int64))
        columns["index"].append(offset + frame_index)
        columns["task_index"].append(np.zeros(n, np.int64))

        row: dict[str, Any] = {"episode_index": ei, "tasks": [task_text], "length": n,
                               "data/chunk_index": 0, "data/file_index": 0,
                               "dataset_from_index": offset, "dataset_to_index": offset + n}
        stats = {key: _stats(arr) for key, arr in cols.items() if features[key]["dtype"] != "bool"}
        stats["timestamp"] = _stats(columns["timestamp"][-1])
        stats["frame_index"] = _stats(frame_index)
        stats["episode_index"] = _stats(columns["episode_index"][-1])
        stats["index"] = _stats(columns["index"][-1])
        stats["task_index"] = _stats(columns["task_index"][-1])
        camera_ticks: dict[str, list[list[float]]] = {}
        for cam in layout.cameras:
            cs = ep[f"camera/{cam}"]
            ct = np.asarray(cs["t"], np.float64)
            color = np.asarray(cs["color"])
            idx = _hold_index(ct, ticks)
            held = color[idx]
            key = f"observation.images.{cam}"
            start = sum(len(v) for v in video_frames[cam])
            video_frames[cam].append(held)
            row[f"videos/{key}/chunk_index"] = 0
            row[f"videos/{key}/file_index"] = 0
            row[f"videos/{key}/from_timestamp"] = start / fps
            row[f"videos/{key}/to_timestamp"] = (start + n) / fps
            stats[key] = _image_stats(held)
            # the tick at which each recorded image first appears (images before the first tick: tick 0)
            first_tick = np.searchsorted(ticks, ct - 1e-9, side="left").clip(0, n - 1)
            camera_ticks[cam] = [[int(i), float(t)] for i, t in zip(first_tick, ct, strict=True)]
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        for key, st in stats.items():
            for stat, value in st.items():
                row[f"stats/{key}/{stat}"] = value
        ep_rows.append(row)
        ep_stats.append(stats)
        attrs = {k: v for k, v in ep.attrs.items() if k != "complete"}
        meta_eps.append({"episode_index": ei, "source": ep.name, "attrs": attrs, "camera_ticks": camera_ticks})
        offset += n

    out.mkdir(parents=True, exist_ok=True)
    # frames
    table = _table(pa, columns, features)
    path = out / DATA_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")
    # videos
    report = ExportReport(out, episodes=len(episodes), frames=offset, native_samples_per_tick=k_native)
    for cam in layout.cameras:
        key = f"observation.images.{cam}"
        frames = np.concatenate(video_frames[cam])
        info = _encode(out / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0), frames, fps, vcodec,
                       crf)
        h, w = frames.shape[1:3]
        features[key] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                         "info": info}
        report.videos[cam] = len(frames)
    for k, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                     ("index", "int64"), ("task_index", "int64")):
        features[k] = _feature(dtype, [1], None)
    # episodes, tasks, stats, info
    ep_table = pa.Table.from_pylist(ep_rows)
    path = out / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(ep_table, path)
    _write_tasks(pa, pq, out / TASKS_PATH, [task_text])
    stats_all = {key: _merge_stats([s[key] for s in ep_stats]) for key in ep_stats[0]}
    _write_json(out / "meta/stats.json", stats_all)
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": len(episodes),
        "total_frames": offset, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB, "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
        "fps": fps, "splits": {"train": f"0:{len(episodes)}"}, "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if layout.cameras else None, "features": features,
    }
    _write_json(out / "meta/info.json", info)
    _write_json(out / DPAFTG_META, {
        "format": "dpaftg-lerobot", "version": 1, "source_store": str(store_path),
        "layout": {"robot_order": list(layout.robots), "dofs": list(layout.dofs),
                   "force_sensor_order": list(layout.sensors), "gripper_order": list(layout.grippers),
                   "camera_order": list(layout.cameras), "control_hz": fps, "planner_hz": layout.planner_hz,
                   "gripper_stream": has_gripper_stream},
        "episodes": meta_eps})
    return report


def _table(pa: Any, columns: Mapping[str, list[np.ndarray]], features: Mapping[str, Mapping[str, Any]]) -> Any:
    arrays, names = [], []
    for key, parts in columns.items():
        data = np.concatenate(parts)
        dtype = features[key]["dtype"] if key in features else str(data.dtype)
        np_dtype = {"float32": np.float32, "float64": np.float64, "int64": np.int64, "bool": np.bool_}[dtype]
        data = data.astype(np_dtype)
        if key in features and features[key]["shape"] != [1]:  # a fixed-length list per frame
            flat = pa.array(data.reshape(-1))
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, int(data.reshape(len(data), -1).shape[1])))
        else:
            arrays.append(pa.array(data.reshape(-1)))
        names.append(key)
    return pa.Table.from_arrays(arrays, names=names)


def _write_tasks(pa: Any, pq: Any, path: Path, tasks: list[str]) -> None:
    """tasks.parquet as pandas writes a frame indexed by "task" (LeRobot reads it with pandas.read_parquet)."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3"}
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4) + "\n", encoding="utf-8")
