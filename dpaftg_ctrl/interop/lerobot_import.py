"""A LeRobot v3.0 dataset back into an episode store (``dpaftg import lerobot``; docs/lerobot.md)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.interop.lerobot_format import DPAFTG_META, read_frames, read_video

__all__ = ["import_lerobot"]


def _split_names(names: Sequence[str], kinds: Sequence[str]) -> dict[str, dict[str, list[int]]]:
    """``<part>.<kind><j>`` names -> {kind: {part: [column indices]}}, for the kinds given."""
    out: dict[str, dict[str, list[int]]] = {k: {} for k in kinds}
    for i, name in enumerate(names):
        part, _, rest = str(name).rpartition(".")
        for kind in sorted(kinds, key=len, reverse=True):
            if rest.startswith(kind) and rest[len(kind):].isdigit():
                out[kind].setdefault(part, []).append(i)
                break
    return out


def _layout_from_info(info: Mapping[str, Any], meta: Mapping[str, Any] | None) -> dict[str, Any]:
    if meta is not None:
        return dict(meta["layout"])
    feats = info["features"]
    for key in ("observation.state", "action"):
        if key not in feats:
            raise ValueError(f"no '{key}' feature: cannot map this dataset onto an episode store")
    names = feats["observation.state"].get("names")
    if not isinstance(names, list):
        raise ValueError("observation.state has no list of names: cannot tell joints from other values")
    parts = _split_names(names, ["q", "qd"])
    robots = list(parts["q"])
    if not robots or [len(parts["qd"].get(r, [])) for r in robots] != [len(parts["q"][r]) for r in robots]:
        raise ValueError("observation.state names do not follow '<robot>.q<j>' ... '<robot>.qd<j>' "
                         f"(the names this project exports); got {names[:6]}...")
    grippers = [str(n).rsplit(".", 1)[0] for n in names if str(n).endswith(".width")]
    sensors = []
    if "observation.wrench" in feats:
        sensors = list(dict.fromkeys(str(n).rsplit(".", 1)[0] for n in feats["observation.wrench"]["names"]))
    cams = [k.removeprefix("observation.images.") for k, f in feats.items()
            if k.startswith("observation.images.") and f.get("dtype") == "video"]
    return {"robot_order": robots, "dofs": [len(parts["q"][r]) for r in robots], "force_sensor_order": sensors,
            "gripper_order": grippers, "camera_order": cams, "control_hz": info["fps"],
            "planner_hz": float(info["fps"]), "gripper_stream": False}


def import_lerobot(root: str | Path, store_path: str | Path, *, mode: str = "a") -> list[str]:
    """Write each episode of the LeRobot v3 dataset at ``root`` into the episode store at ``store_path``.

    Datasets this project exported come back stream for stream (``meta/dpaftg.json``); other datasets map
    where their features do: ``observation.state`` named ``<robot>.q<j>``, ``<robot>.qd<j>``,
    ``<gripper>.width``; ``action`` as joint velocities then gripper widths; ``observation.wrench``;
    ``observation.images.<camera>`` videos (an image each frame). Returns the new episodes' names."""
    from dpaftg_ctrl.recording import EpisodeStore

    root = Path(root)
    info, cols, eps = read_frames(root)
    meta_path = root / DPAFTG_META
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else None
    layout = _layout_from_info(info, meta)
    n_j = int(sum(layout["dofs"]))
    grippers, sensors, cams = layout["gripper_order"], layout["force_sensor_order"], layout["camera_order"]
    meta_eps = {e["episode_index"]: e for e in (meta or {}).get("episodes", [])}
    store = EpisodeStore(store_path, mode=mode)
    written = []
    for row in eps:
        ei = int(row["episode_index"])
        sel = np.flatnonzero(cols["episode_index"] == ei)
        sel = sel[np.argsort(cols["frame_index"][sel], kind="stable")]
        n = len(sel)
        if n != int(row["length"]):
            raise ValueError(f"episode {ei}: {n} frames in data, {row['length']} in meta/episodes")
        c = {k: v[sel] for k, v in cols.items()}
        m = meta_eps.get(ei, {})
        attrs = dict(m.get("attrs") or {})
        attrs.setdefault("robot_order", layout["robot_order"])
        attrs.setdefault("dofs", layout["dofs"])
        attrs.setdefault("force_sensor_order", sensors)
        attrs.setdefault("gripper_order", grippers)
        attrs.setdefault("camera_order", cams)
        attrs.setdefault("control_hz", layout["control_hz"])
        attrs.setdefault("planner_hz", layout["planner_hz"])
        attrs.setdefault("source", f"lerobot:{root}#episode_{ei}")
        if row.get("tasks"):
            attrs.setdefault("task", row["tasks"][0])
        events = attrs.pop("events", [])
        ticks = (np.asarray(c["dpaftg.t"], np.float64).reshape(n) if "dpaftg.t" in c
                 else np.asarray(c["timestamp"], np.float64).reshape(n))
        state = np.asarray(c["observation.state"], np.float64).reshape(n, -1)
        action = np.asarray(c["action"], np.float64).reshape(n, -1)
        wrench = (np.asarray(c["observation.wrench"], np.float64).reshape(n, -1) if "observation.wrench" in c
                  else np.zeros((n, 0)))
        nominal = (np.asarray(c["dpaftg.nominal_action"], np.float64).reshape(n, -1)
                   if "dpaftg.nominal_action" in c else action[:, :n_j])
        phase = np.asarray(c.get("dpaftg.phase", np.full(n, -1)), np.int64).reshape(n)
        skill = np.asarray(c.get("dpaftg.skill", np.full(n, -1)), np.int64).reshape(n)
        w = store.create_episode({}, flush_rows=600)
        try:
            for i in range(n):
                w.append("control", float(ticks[i]), action=nominal[i], command=action[i, :n_j],
                         gripper_cmd=action[i, n_j:], q=state[i, :n_j], qd=state[i, n_j:2 * n_j],
                         wrench=wrench[i], phase=int(phase[i]), skill=int(skill[i]))
            for gi, g in enumerate(grippers):
                width = state[:, 2 * n_j + gi]
                if layout.get("gripper_stream") and "dpaftg.gripper_force" in c:
                    force = np.asarray(c["dpaftg.gripper_force"], np.float64).reshape(n, -1)[:, gi]
                    grasped = np.asarray(c["dpaftg.gripper_grasped"], bool).reshape(n, -1)[:, gi]
                    for i in range(n):
                        w.append(f"gripper/{g}", float(ticks[i]), width=float(width[i]), force=float(force[i]),
                                 grasped=bool(grasped[i]))
            _import_wrenches(w, c, sensors, ticks, wrench)
            for cam in cams:
                key = f"observation.images.{cam}"
                vpath = root / info["video_path"].format(video_key=key, chunk_index=row[f"videos/{key}/chunk_index"],
                                                         file_index=row[f"videos/{key}/file_index"])
                _, frames = read_video(vpath, row[f"videos/{key}/from_timestamp"], row[f"videos/{key}/to_timestamp"])
                if len(frames) != n:
                    raise ValueError(f"episode {ei}: {len(frames)} frames of {key} for {n} data frames")
                camera_ticks = (m.get("camera_ticks") or {}).get(cam)
                if camera_ticks is None:
                    camera_ticks = [[i, float(ticks[i])] for i in range(n)]
                for tick, stamp in camera_ticks:
                    w.append(f"camera/{cam}", float(stamp), color=frames[int(tick)])
            for ev in events:
                w.add_event(ev)
            w.close(complete=True, **attrs)
        except BaseException:
            w.close(complete=False)
            raise
        written.append(w.name)
    return written


def _import_wrenches(w: Any, c: Mapping[str, np.ndarray], sensors: Sequence[str], ticks: np.ndarray,
                     wrench: np.ndarray) -> None:
    n = len(ticks)
    if "observation.wrench_native" in c and sensors:
        n_s = len(sensors)
        vals = np.asarray(c["observation.wrench_native"], np.float64).reshape(n, n_s, -1, 6)
        stamps = np.asarray(c["dpaftg.wrench_native_t"], np.float64).reshape(n, n_s, -1)
        count = np.asarray(c["dpaftg.wrench_native_count"], np.int64).reshape(n, n_s)
        for si, s in enumerate(sensors):
            for i in range(n):
                for k in range(int(count[i, si])):
                    v = vals[i, si, k]
                    w.append(f"wrench/{s}", float(stamps[i, si, k]), force=v[:3], torque=v[3:])
        return
    for si, s in enumerate(sensors):  # only the control loop's samples: one per tick
        for i in range(n):
            v = wrench[i, 6 * si: 6 * si + 6]
            w.append(f"wrench/{s}", float(ticks[i]), force=v[:3], torque=v[3:])
