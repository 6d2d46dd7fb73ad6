"""A Rerun view of a cell (the ``rerun`` extra): ``dpaftg view --rerun`` of a recording or live from the bus,
``--save FILE.rrd`` to write it to a file instead of a viewer.

Entities, on the timeline ``time`` (the cell clock, seconds; simulated time in simulation):

- ``world/<robot>/iiwa7/...``: each arm from the project URDF (Rerun's URDF loader: the links' cylinders), its
  frames prefixed ``<robot>/``, its base at the cell's ``base_pose`` (``world/<robot>/base``); posed at the
  measured joints by one ``Transform3D`` per joint (``world/<robot>/joints/<joint>``) at the control rate;
- ``world/<robot>/wrench/<sensor>``: the sensor's force (1 cm per N) and torque (10 cm per N m) as arrows in
  the sensor's frame (``<robot>/<frame>``);
- ``cameras/<name>``: each camera's images (in a recording: the frames the planner read);
- ``plots/q/<robot>/<joint>`` and ``plots/qd/...`` at the control rate, ``plots/wrench/<sensor>/<fx..tz>`` at the
  sensor's native rate, ``plots/gripper/<name>/width``;
- ``planner/skill``, ``planner/plan_age`` (s, each control tick), ``planner/latency``;
- ``shield/change/<robot>`` (max |command - nominal| over the arm's joints, rad/s), ``shield/active_rows`` (how
  many of the filter's limits are active), ``shield/rows/<limit>`` (1 while that limit is active);
- ``events``: the safety events as a text log (STOP as ERROR, WARNING as WARN), with the episode's start and end.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr

from dpaftg_ctrl.types import Severity

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig

__all__ = ["TIMELINE", "CellView", "LiveView", "close", "log_recording", "open_stream", "view_live",
           "view_recording"]

TIMELINE = "time"
FORCE_SCALE = 0.01  # m of arrow per N
TORQUE_SCALE = 0.1  # m of arrow per N m
WRENCH_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")
_LEVEL = {"STOP": "ERROR", "WARNING": "WARN", "INFO": "INFO"}


def open_stream(save: str | Path | None, *, spawn: bool = False, name: str = "") -> rr.RecordingStream:
    """A recording stream writing to ``save`` (an .rrd file), else to a viewer it spawns (``spawn``)."""
    rec = rr.RecordingStream("dpaftg")
    if name:
        rec.send_recording_name(name)
    if save is not None:
        rec.save(str(save))
    elif spawn:
        import shutil
        import sys

        # the viewer ships in the rerun-sdk wheel, as bin/rerun beside this Python (found when not on PATH)
        beside = Path(sys.executable).with_name("rerun")
        exe = None if shutil.which("rerun") or not beside.is_file() else str(beside)
        rr.spawn(executable_path=exe, recording=rec)
    return rec


def close(rec: rr.RecordingStream) -> None:
    """Flush everything logged and close the stream's file or viewer connection."""
    rec.flush()
    rec.disconnect()


class CellView:
    """Logs one cell's robots, sensors and cameras to a recording stream (static parts on construction)."""

    def __init__(self, rec: rr.RecordingStream, robots: Sequence[Mapping[str, Any]],
                 sensors: Sequence[Mapping[str, Any]] = ()) -> None:
        """``robots``: ``{name, model, xyz, rpy}``; ``sensors``: ``{name, robot, frame}``."""
        from dpaftg_ctrl.robot_model import urdf_path

        self.rec = rec
        self.trees: dict[str, Any] = {}
        self.joints: dict[str, list[Any]] = {}
        self.sensor_robot = {s["name"]: s["robot"] for s in sensors}
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for r in robots:
            name = r["name"]
            tree = rr.urdf.UrdfTree.from_file_path(urdf_path(r.get("model", "iiwa7")),
                                                   entity_path_prefix=f"world/{name}", frame_prefix=f"{name}/")
            tree.log_to_recording(rec)
            root = f"{name}/{tree.root_link().name}"
            rot = _rpy_matrix(r.get("rpy", (0.0, 0.0, 0.0)))
            rec.log(f"world/{name}/base", rr.Transform3D(translation=list(r.get("xyz", (0.0, 0.0, 0.0))),
                                                         mat3x3=rot, parent_frame="tf#/world", child_frame=root),
                    static=True)
            self.trees[name] = tree
            self.joints[name] = [j for j in tree.joints() if j.num_values == 1 and j.joint_type != "fixed"]
        for s in sensors:
            rec.log(self._wrench_path(s["name"]), rr.CoordinateFrame(f"{s['robot']}/{s['frame']}"), static=True)

    def _wrench_path(self, sensor: str) -> str:
        return f"world/{self.sensor_robot[sensor]}/wrench/{sensor}"

    # -- columns (a recording: whole streams at once) -------------------------------------------------
    def joints_columns(self, robot: str, t: np.ndarray, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        index = [rr.TimeColumn(TIMELINE, duration=t)]
        for i, joint in enumerate(self.joints[robot]):
            self.rec.send_columns(f"world/{robot}/joints/{joint.name}", indexes=index,
                                  columns=joint.compute_transform_columns(q[:, i], clamp=False))
            self.scalars(f"plots/q/{robot}/{joint.name}", t, q[:, i])
            if qd is not None:
                self.scalars(f"plots/qd/{robot}/{joint.name}", t, qd[:, i])

    def wrench_columns(self, sensor: str, t: np.ndarray, wrench: np.ndarray, *, arrows: bool) -> None:
        for k, axis in enumerate(WRENCH_AXES):
            self.scalars(f"plots/wrench/{sensor}/{axis}", t, wrench[:, k])
        if arrows:
            vectors = np.concatenate([wrench[:, None, :3] * FORCE_SCALE, wrench[:, None, 3:] * TORQUE_SCALE], axis=1)
            self.rec.send_columns(self._wrench_path(sensor), indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                                  columns=rr.Arrows3D.columns(vectors=vectors.reshape(-1, 3),
                                                              colors=[[230, 60, 40], [60, 90, 230]] * len(t))
                                  .partition([2] * len(t)))

    def scalars(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        if len(t):
            self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                                  columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))

    # -- one sample at a time (live) -------------------------------------------------------------------
    def joints_at(self, robot: str, t: float, q: np.ndarray) -> None:
        self.rec.set_time(TIMELINE, duration=t)
        for i, joint in enumerate(self.joints.get(robot, [])):
            self.rec.log(f"world/{robot}/joints/{joint.name}", joint.compute_transform(float(q[i]), clamp=False))
            self.rec.log(f"plots/q/{robot}/{joint.name}", rr.Scalars(float(q[i])))

    def wrench_at(self, sensor: str, t: float, wrench: np.ndarray) -> None:
        self.rec.set_time(TIMELINE, duration=t)
        if sensor in self.sensor_robot:
            self.rec.log(self._wrench_path(sensor), rr.Arrows3D(
                vectors=[wrench[:3] * FORCE_SCALE, wrench[3:] * TORQUE_SCALE], colors=[[230, 60, 40], [60, 90, 230]]))
        for k, axis in enumerate(WRENCH_AXES):
            self.rec.log(f"plots/wrench/{sensor}/{axis}", rr.Scalars(float(wrench[k])))

    def event(self, t: float, severity: str, text: str) -> None:
        self.rec.set_time(TIMELINE, duration=t)
        self.rec.log("events", rr.TextLog(text, level=_LEVEL.get(severity, "INFO")))


def _rpy_matrix(rpy: Sequence[float]) -> list[list[float]]:
    from dpaftg_ctrl.robot_model import pose_matrix

    return pose_matrix((0.0, 0.0, 0.0), tuple(rpy))[:3, :3].tolist()


# -- recordings -------------------------------------------------------------------------------------------
def _robots_of(attrs: Mapping[str, Any], cfg: CellConfig | None) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Robot placements and sensor frames: from the cell config when given, else the recording's order with
    default placements (the recording stores no poses)."""
    if cfg is not None:
        robots = [{"name": r.name, "model": r.model, "xyz": r.base_pose.xyz, "rpy": r.base_pose.rpy}
                  for r in cfg.robots]
        sensors = [{"name": s.name, "robot": s.robot, "frame": s.frame} for s in cfg.force_sensors]
        return robots, sensors
    order = list(attrs.get("robot_order", []))
    robots = [{"name": n, "model": "iiwa7", "xyz": (0.0, 0.9 * (i - (len(order) - 1) / 2), 0.0)}
              for i, n in enumerate(order)]
    sensors = [{"name": s, "robot": order[0], "frame": "ft_sensor"} for s in attrs.get("force_sensor_order", [])
               if order]
    return robots, sensors


def log_recording(rec: rr.RecordingStream, ep: Any, cfg: CellConfig | None = None) -> dict[str, int]:
    """Log one recorded episode (``EpisodeStore.read``); returns rows logged per stream (for the summary)."""
    attrs = ep.attrs
    robots, sensors = _robots_of(attrs, cfg)
    view = CellView(rec, robots, sensors)
    counts: dict[str, int] = {}
    streams = set(ep.streams)
    order = [r["name"] for r in robots]
    dofs = [len(view.joints[n]) for n in order]
    cuts = np.cumsum([0, *dofs])
    if "control" in streams:
        ctrl = ep["control"]
        t = np.asarray(ctrl["t"], dtype=np.float64)
        counts["control"] = len(t)
        for i, name in enumerate(order):
            cols = slice(cuts[i], cuts[i + 1])
            view.joints_columns(name, t, ctrl["q"][:, cols], ctrl["qd"][:, cols] if "qd" in ctrl else None)
            change = np.abs(ctrl["command"][:, cols] - ctrl["action"][:, cols]).max(axis=1)
            view.scalars(f"shield/change/{name}", t, change)
        for k, sensor in enumerate(attrs.get("force_sensor_order", [])):  # arrows at the control rate
            if sensor in view.sensor_robot and ctrl["wrench"].size:
                rec.send_columns(view._wrench_path(sensor), indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                                 columns=_arrow_columns(ctrl["wrench"][:, 6 * k:6 * k + 6]))
        view.scalars("planner/skill_active", t, ctrl["skill"])
        if "plan" in streams:
            plan = ep["plan"]
            visible = np.asarray(plan["visible_t"], dtype=np.float64)
            idx = np.searchsorted(visible, t, side="right") - 1
            seen = idx >= 0
            view.scalars("planner/plan_age", t[seen], t[seen] - np.asarray(plan["t"])[idx[seen]])
    if "plan" in streams:
        plan = ep["plan"]
        counts["plan"] = len(plan["t"])
        view.scalars("planner/skill", np.asarray(plan["visible_t"]), plan["skill"])
        view.scalars("planner/latency", np.asarray(plan["visible_t"]), plan["latency"])
    if "shield" in streams:
        sh = ep["shield"]
        t_s = np.asarray(sh["t"], dtype=np.float64)
        mask = np.asarray(sh["active"], dtype=np.int64)
        counts["shield"] = len(t_s)
        rows = list(attrs.get("shield_rows", []))
        for bit, row in enumerate(rows):
            view.scalars(f"shield/rows/{row}", t_s, (mask >> bit) & 1)
        view.scalars("shield/active_rows", t_s, [int(m).bit_count() for m in mask])  # how many, even if none
    for stream in sorted(streams):
        data = ep[stream]
        t_n = np.asarray(data["t"], dtype=np.float64)
        if stream.startswith("wrench/"):
            view.wrench_columns(stream[7:], t_n, np.concatenate([data["force"], data["torque"]], axis=1),
                                arrows=False)
            counts[stream] = len(t_n)
        elif stream.startswith("gripper/"):
            view.scalars(f"plots/gripper/{stream[8:]}/width", t_n, data["width"])
            counts[stream] = len(t_n)
        elif stream.startswith("camera/"):
            name = stream[7:]
            for stamp, color in zip(t_n, data["color"], strict=True):
                rec.set_time(TIMELINE, duration=float(stamp))
                rec.log(f"cameras/{name}", rr.Image(np.asarray(color, dtype=np.uint8)))
            counts[stream] = len(t_n)
    _log_events(view, ep, counts)
    return counts


def _arrow_columns(wrench: np.ndarray) -> Any:
    n = len(wrench)
    vectors = np.stack([wrench[:, :3] * FORCE_SCALE, wrench[:, 3:6] * TORQUE_SCALE], axis=1).reshape(-1, 3)
    return rr.Arrows3D.columns(vectors=vectors, colors=np.tile([[230, 60, 40], [60, 90, 230]], (n, 1))).partition(
        [2] * n)


def _log_events(view: CellView, ep: Any, counts: dict[str, int]) -> None:
    attrs = ep.attrs
    t0 = float(ep["control"]["t"][0]) if "control" in ep.streams and len(ep["control"]["t"]) else 0.0
    view.event(t0, "INFO", f"episode {ep.name}: cell {attrs.get('cell')}, policy {attrs.get('policy')}, seed "
                           f"{attrs.get('seed')}, shape {attrs.get('shape')}")
    events = list(attrs.get("events", []))
    for e in events:
        view.event(float(e["stamp"]), str(e.get("severity", "INFO")),
                   f"{e.get('kind')} {e.get('source')}: {e.get('message')}")
    counts["events"] = len(events)
    m = attrs.get("metrics") or {}
    if m:
        end = f"aborted: {m.get('abort_reason')}" if m.get("aborted") else (
            "completed" if m.get("completed") else "ran to its time limit")
        view.event(t0 + float(m.get("duration", 0.0)), "INFO",
                   f"episode end after {float(m.get('duration', 0.0)):.2f} s, {m.get('ticks')} ticks, "
                   f"{m.get('plans')} plans: {end}")


def view_recording(path: Path, episode: str | None, save: str | None, cfg: CellConfig | None = None) -> int:
    """``dpaftg view --recording STORE --rerun [--save FILE.rrd]``."""
    from dpaftg_ctrl.runtime.view import recorded_episode

    name, ep = recorded_episode(path, episode)
    rec = open_stream(save, spawn=save is None, name=name)
    counts = log_recording(rec, ep, cfg)
    close(rec)
    where = save if save is not None else "the Rerun viewer"
    print(f"{path} {name} -> {where}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    return 0


# -- live -------------------------------------------------------------------------------------------------
class LiveView:
    """A cell's telemetry (``<prefix>/<cell>/**``) logged as it arrives; ``counts`` says what was logged."""

    def __init__(self, cfg: Any, save: str | None, *, spawn: bool = True) -> None:
        import threading

        robots, sensors = _robots_of({}, cfg)
        self.cfg = cfg
        self.rec = open_stream(save, spawn=spawn and save is None, name=f"{cfg.name} live")
        self.view = CellView(self.rec, robots, sensors)
        self.lock = threading.Lock()
        self.closed = False
        self.counts = {"joints": 0, "wrench": 0, "status": 0, "events": 0, "refused": 0, "late": 0}

    def on_sample(self, sample: Any, keys: Any) -> None:
        from dpaftg_ctrl.bus.codec import (
            STATUS_FILTER_ACTIVE,
            DecodeError,
            EventMsg,
            JointStateMsg,
            StatusMsg,
            WrenchMsg,
            decode,
        )

        try:
            _topic, device = keys.topic(str(sample.key_expr))
            msg = decode(sample.payload.to_bytes())
        except (DecodeError, ValueError):
            self.counts["refused"] += 1
            return
        view, rec = self.view, self.rec
        with self.lock:  # one recording stream, callbacks from zenoh's threads
            if self.closed:
                self.counts["late"] += 1
                return
            if isinstance(msg, JointStateMsg):
                view.joints_at(device, msg.stamp, msg.q)
                self.counts["joints"] += 1
            elif isinstance(msg, WrenchMsg):
                view.wrench_at(device, msg.stamp, np.asarray(msg.wrench, dtype=np.float64))
                self.counts["wrench"] += 1
            elif isinstance(msg, StatusMsg):
                rec.set_time(TIMELINE, duration=msg.stamp)
                rec.log("planner/skill", rr.Scalars(float(msg.skill)))
                rec.log("planner/plan_age", rr.Scalars(float(msg.plan_age)))
                rec.log("shield/active", rr.Scalars(float(bool(msg.flags & STATUS_FILTER_ACTIVE))))
                self.counts["status"] += 1
            elif isinstance(msg, EventMsg):
                e = msg.event
                view.event(e.stamp, Severity(e.severity).name, f"{e.kind.value} {e.source}: {e.message}")
                self.counts["events"] += 1

    def run(self, connect: list[str] | None, duration: float | None, stop: Any = None) -> None:
        """Subscribe for ``duration`` seconds (None: until Ctrl-C) or until ``stop`` (a threading.Event) is set;
        then close the stream (samples arriving later are counted as ``late``)."""
        import time

        from dpaftg_ctrl.bus.keys import Keys
        from dpaftg_ctrl.bus.session import open_session

        keys = Keys(self.cfg.bus.key_prefix, self.cfg.name)
        overrides = {"listen": (), "connect": tuple(connect)} if connect else {}
        session = open_session(self.cfg.bus, **overrides)
        sub = session.declare_subscriber(keys.all, lambda sample: self.on_sample(sample, keys))
        t0 = time.monotonic()
        try:
            while (duration is None or time.monotonic() - t0 < duration) and not (stop is not None and stop.is_set()):
                time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        finally:
            sub.undeclare()
            session.close()
            with self.lock:
                self.closed = True
                close(self.rec)


def view_live(cfg: Any, connect: list[str] | None, duration: float | None, save: str | None) -> int:
    """``dpaftg view --cell C --rerun [--save FILE.rrd]``: the cell's telemetry as it arrives."""
    live = LiveView(cfg, save)
    live.run(connect, duration)
    print(f"live view of cell '{cfg.name}' -> {save or 'the Rerun viewer'}: "
          + ", ".join(f"{k} {v}" for k, v in live.counts.items()))
    return 0
