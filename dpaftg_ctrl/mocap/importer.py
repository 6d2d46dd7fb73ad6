"""MoCap demonstrations into episodes of the ``dpaftg collect`` format (see docs/mocap.md).

Pipeline: clean each arm's rigid-body track (tracks.py) -> map MoCap time onto the host clock of the F/T,
gripper and camera logs (the calibration's clock method) -> resample the tool poses on the control grid
(control_hz, one clock, t = 0 at the episode start) -> world tool poses (MoCap-to-world, rigid-body-to-tool)
-> each arm's differential IK inside the shield's limits (robot_model/ik.py) -> check the limits and the
tool-tip residual -> write ``control`` (q, qd, action = command = joint-velocity commands, gripper_cmd,
wrench held from the newest sample, phase = skill = -1: unlabelled), ``wrench/<sensor>`` at its native rate,
``gripper/<name>`` and ``camera/<name>``. An episode that fails a check is refused with the time and the reason
and nothing is written.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dpaftg_ctrl.mocap.calibration import ClockAlignment, MocapCalibration
from dpaftg_ctrl.mocap.motive import MotiveTake
from dpaftg_ctrl.mocap.tracks import CleanTrack, TrackFault, clean_track, interpolate_poses, quat_to_matrix

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig

__all__ = ["ImportReport", "LogError", "estimate_tap_offset", "import_take", "read_camera_dir", "read_table"]


class LogError(ValueError):
    """A log file (wrench, gripper, camera) that cannot be used; the message names the file and line."""


@dataclass
class ImportReport:
    status: str = "refused"  # "kept" | "refused"
    episode: str | None = None
    refusals: list[dict[str, Any]] = field(default_factory=list)
    faults: list[dict[str, Any]] = field(default_factory=list)
    alignment: dict[str, Any] = field(default_factory=dict)
    ik: dict[str, Any] = field(default_factory=dict)
    streams: dict[str, Any] = field(default_factory=dict)
    duration_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "episode": self.episode, "refusals": self.refusals, "faults": self.faults,
                "alignment": self.alignment, "ik": self.ik, "streams": self.streams,
                "duration_s": round(self.duration_s, 4)}

    def refuse(self, t: float, reason: str, arm: str | None = None) -> None:
        self.refusals.append({"t": round(float(t), 4), "arm": arm, "reason": reason})


def read_table(path: str | Path, required: tuple[str, ...]) -> dict[str, np.ndarray]:
    """A CSV log with a header row (``t`` in seconds on the host clock plus ``required`` columns)."""
    file = str(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise LogError(f"{file}:0: cannot read file: {exc.strerror or exc}") from exc
    if not rows:
        raise LogError(f"{file}:1: empty file")
    head = [c.strip() for c in rows[0]]
    missing = [c for c in ("t", *required) if c not in head]
    if missing:
        raise LogError(f"{file}:1: header lacks columns {missing} (has {head})")
    try:
        data = np.array([[float(c) for c in r] for r in rows[1:] if r], dtype=np.float64)
    except ValueError as exc:
        bad = next(i for i, r in enumerate(rows[1:], start=2) if r and not _numeric(r))
        raise LogError(f"{file}:{bad}: not a number ({exc})") from None
    if data.ndim != 2 or data.shape[0] < 2 or data.shape[1] != len(head):
        raise LogError(f"{file}:2: expected at least 2 rows of {len(head)} values")
    out = {name: data[:, i] for i, name in enumerate(head)}
    if not (np.all(np.isfinite(data)) and np.all(np.diff(out["t"]) > 0)):
        k = int(np.argmax(~np.all(np.isfinite(data), axis=1) | np.r_[False, np.diff(out["t"]) <= 0]))
        raise LogError(f"{file}:{k + 2}: values must be finite and t increasing")
    return out


def _numeric(row: list[str]) -> bool:
    try:
        [float(c) for c in row]
    except ValueError:
        return False
    return True


def read_camera_dir(path: Path, name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``DIR/<name>.npz`` with ``t`` (host clock, s) and ``color`` (M, H, W, 3) uint8, or ``DIR/<name>/`` with
    image files named by their host time stamp in nanoseconds (``1714650000123456789.png``)."""
    npz = path / f"{name}.npz"
    if npz.is_file():
        with np.load(npz, allow_pickle=False) as z:
            if "t" not in z or "color" not in z:
                raise LogError(f"{npz}:0: needs arrays 't' and 'color'")
            t, color = np.asarray(z["t"], dtype=np.float64), np.asarray(z["color"])
        if color.ndim != 4 or color.shape[-1] != 3 or color.dtype != np.uint8 or len(t) != len(color):
            raise LogError(f"{npz}:0: 'color' must be (M, H, W, 3) uint8 with one 't' per frame")
        return t, color
    folder = path / name
    if folder.is_dir():
        from PIL import Image

        files = sorted((f for f in folder.iterdir() if f.suffix.lower() in (".png", ".jpg", ".jpeg")),
                       key=lambda f: int(f.stem) if f.stem.isdigit() else -1)
        if not files or any(not f.stem.isdigit() for f in files):
            raise LogError(f"{folder}:0: image files must be named by their time stamp in ns")
        t = np.array([int(f.stem) * 1e-9 for f in files])
        color = np.stack([np.asarray(Image.open(f).convert("RGB"), dtype=np.uint8) for f in files])
        return t, color
    return None


def _events(t: np.ndarray, signal: np.ndarray, threshold: float, quiet_s: float) -> np.ndarray:
    """Times where ``signal`` rises through ``threshold`` after at least ``quiet_s`` below it."""
    above = signal >= threshold
    out = []
    last_above = -math.inf
    for k in range(1, len(t)):
        if above[k] and not above[k - 1] and t[k] - last_above >= quiet_s:
            out.append(t[k])
        if above[k]:
            last_above = t[k]
    return np.array(out)


def estimate_tap_offset(tip_t: np.ndarray, tip_pos: np.ndarray, ft_t: np.ndarray, force: np.ndarray,
                        clock: ClockAlignment) -> dict[str, Any]:
    """Offset (t_host = t_mocap + offset) that matches F/T tap onsets to the tip's deceleration peaks.

    Returns method, offset_s, residual_s (RMS of the matched events' time differences), matched events."""
    f_events = _events(ft_t, np.linalg.norm(force, axis=1), clock.tap_force_n, 0.2)
    vel = np.gradient(tip_pos, tip_t, axis=0)
    speed = np.linalg.norm(vel, axis=1)
    decel = -np.gradient(speed, tip_t)
    peak = np.nanmax(decel) if decel.size else 0.0
    cand = [k for k in range(1, len(decel) - 1)
            if decel[k] >= 0.3 * peak and decel[k] >= decel[k - 1] and decel[k] >= decel[k + 1]]
    m_events: list[float] = []
    for k in cand:
        if not m_events or tip_t[k] - m_events[-1] >= 0.2:
            m_events.append(float(tip_t[k]))
    m_arr = np.array(m_events)
    if len(f_events) < 2 or len(m_arr) < 2:
        raise ValueError(f"clock taps: {len(f_events)} F/T taps (|F| >= {clock.tap_force_n} N) and "
                         f"{len(m_arr)} tip impacts found; at least 2 of each are needed")
    frame = float(np.median(np.diff(tip_t)))
    tol = 1.5 * frame
    best: tuple[int, float, float] | None = None
    for e in f_events:
        for m in m_arr:
            o = e - m
            if abs(o - clock.offset_s) > clock.search_s:
                continue
            diffs = [min(abs(ei - (m_arr + o))) for ei in f_events]
            matched = [d for d in diffs if d <= tol]
            score = (len(matched), -float(np.mean(matched)) if matched else 0.0)
            if best is None or score > (best[0], -best[2]):
                best = (len(matched), o, float(np.mean(matched)) if matched else 0.0)
    if best is None or best[0] < 2:
        raise ValueError(f"clock taps: no offset within {clock.search_s} s of {clock.offset_s} s matches 2 or more "
                         "taps")
    o = best[1]
    pairs = []
    for e in f_events:
        j = int(np.argmin(np.abs(e - (m_arr + o))))
        if abs(e - (m_arr[j] + o)) <= tol:
            pairs.append(e - m_arr[j])
    offset = float(np.median(pairs))
    res = float(np.sqrt(np.mean((np.array(pairs) - offset) ** 2)))
    return {"method": "taps", "offset_s": offset, "residual_s": res, "matched_taps": len(pairs),
            "ft_taps": len(f_events), "tip_impacts": len(m_arr),
            "note": f"event times resolved to the MoCap frame ({frame * 1000:.1f} ms)"}


def _tool_poses(track: CleanTrack, t_mocap: np.ndarray, world_mocap: np.ndarray, body_tool: np.ndarray
                ) -> np.ndarray:
    pos, quat = interpolate_poses(track.t, track.position, track.quat_xyzw, t_mocap)
    body = np.tile(np.eye(4), (len(t_mocap), 1, 1))
    body[:, :3, :3] = quat_to_matrix(quat)
    body[:, :3, 3] = pos
    return world_mocap @ body @ body_tool


def import_take(cfg: CellConfig, cal: MocapCalibration, take: MotiveTake, wrenches: Mapping[str, dict[str, np.ndarray]],
                *, gripper_logs: Mapping[str, dict[str, np.ndarray]] | None = None,
                cameras: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None, store: Any = None,
                attrs: Mapping[str, Any] | None = None) -> ImportReport:
    """Import one take; writes one episode into ``store`` (an EpisodeStore) unless refused (see module doc)."""
    from dpaftg_ctrl.robot_model.ik import DifferentialIK, IKLimits

    report = ImportReport()
    gripper_logs = dict(gripper_logs or {})
    cameras = dict(cameras or {})
    robots = {r.name: r for r in cfg.robots}
    sensors = [s.name for s in cfg.force_sensors]
    for s in sensors:
        if s not in wrenches:
            raise LogError(f"no wrench log for force sensor '{s}' of cell '{cfg.name}'")
    # 1. tracks
    clean: dict[str, CleanTrack] = {}
    for arm, spec in cal.arms.items():
        track = clean_track(take.body(spec.rigid_body), take.t, cal.track)
        clean[arm] = track
        report.faults += [f.to_dict() for f in track.faults]
        if track.refused is not None:
            f = track.refused
            report.refuse(f.t_start, f"track '{spec.rigid_body}': {f.kind} at t={f.t_start:.3f}-{f.t_end:.3f} s "
                                     f"({f.frames} frames): {f.detail}", arm)
    if report.refusals:
        return report
    # 2. clock
    if cal.clock.method == "offset":
        report.alignment = {"method": "offset", "offset_s": cal.clock.offset_s, "residual_s": None,
                            "note": "offset given in the calibration file; not measured by this import"}
    else:
        sensor_robot = {s.name: s.robot for s in cfg.force_sensors}
        s0 = sensors[0]
        arm = sensor_robot[s0]
        if arm not in clean:
            raise LogError(f"clock taps: the F/T sensor's robot '{arm}' has no track in the calibration")
        trk = clean[arm]
        b2t = cal.arms[arm].body_to_tool.matrix()
        tip = (quat_to_matrix(trk.quat_xyzw) @ b2t[:3, 3]) + trk.position
        w = wrenches[s0]
        try:
            report.alignment = estimate_tap_offset(trk.t, tip, w["t"],
                                                   np.column_stack([w["fx"], w["fy"], w["fz"]]), cal.clock)
        except ValueError as exc:
            report.refuse(0.0, str(exc))
            return report
    offset = float(report.alignment["offset_s"])
    # 3. span and control grid on the host clock
    starts = [tr.t[0] + offset for tr in clean.values()] + [wrenches[s]["t"][0] for s in sensors]
    ends = [tr.t[-1] + offset for tr in clean.values()] + [wrenches[s]["t"][-1] for s in sensors]
    t0, t1 = max(starts), min(ends)
    dt = 1.0 / cfg.rates.control_hz
    if t1 - t0 < 10 * dt:
        report.refuse(0.0, f"the MoCap tracks and the F/T logs overlap for {max(t1 - t0, 0.0):.3f} s only "
                           f"(clock offset {offset:.3f} s)")
        return report
    n = math.floor((t1 - t0) / dt + 1e-9) + 1
    grid = t0 + dt * np.arange(n)
    report.duration_s = float(grid[-1] - grid[0])
    # 4.-5. targets, IK, checks
    world_mocap = cal.mocap_to_world.matrix()
    q_all: dict[str, np.ndarray] = {}
    cmd_all: dict[str, np.ndarray] = {}
    for name, rcfg in robots.items():
        model = rcfg.robot_model()
        limits = IKLimits.from_cell(model, cfg.safety, name)
        posture = np.asarray(cal.posture.get(name) or rcfg.initial_q
                             or 0.5 * (model.limits.q_min + model.limits.q_max), dtype=np.float64)
        if name not in cal.arms:
            q_all[name] = np.tile(posture, (n, 1))
            cmd_all[name] = np.zeros((n, model.dof))
            report.ik[name] = {"note": "no track: held at its posture"}
            continue
        targets = _tool_poses(clean[name], grid - offset, world_mocap, cal.arms[name].body_to_tool.matrix())
        if limits.workspace is not None:
            lo, hi = limits.workspace
            p = targets[:, :3, 3]
            out = np.flatnonzero(np.any(p < lo, axis=1) | np.any(p > hi, axis=1))
            if out.size:
                k = int(out[0])
                report.refuse(grid[k] - t0, f"tool target {np.round(p[k], 3).tolist()} leaves the workspace box "
                                            f"{list(lo)}..{list(hi)}", name)
                continue
        ik = DifferentialIK(model, rcfg.tool_frame, limits, dt, posture, posture_weight=cal.ik.posture_weight,
                            posture_gain=cal.ik.posture_gain, iterations=cal.ik.iterations,
                            rotation_weight_m=cal.ik.rotation_weight_m)
        res = ik.track(targets, posture)
        tol_p, tol_r = cal.ik.position_tolerance_m, cal.ik.rotation_tolerance_rad
        report.ik[name] = {
            "tool_frame": rcfg.tool_frame, "steps": n,
            "max_position_error_m": float(res.position_error.max()),
            "rms_position_error_m": float(np.sqrt(np.mean(res.position_error ** 2))),
            "max_rotation_error_rad": float(res.rotation_error.max()),
            "initial_error": {"position_m": res.initial_error[0], "rotation_rad": res.initial_error[1]},
            "bounds": {"position_tolerance_m": tol_p, "rotation_tolerance_rad": tol_r},
            "limits": {"velocity_fraction": cfg.safety.velocity_fraction,
                       "acceleration": limits.qdd_max.tolist(), "position_margin": cfg.safety.position_margin,
                       "workspace": None if limits.workspace is None else [list(limits.workspace[0]),
                                                                            list(limits.workspace[1])]}}
        bad = np.flatnonzero((res.position_error > tol_p) | (res.rotation_error > tol_r))
        if bad.size:
            k = int(bad[0])
            why = _binding_text([a for j in range(max(0, k - 5), k + 1) for a in res.active[j]])
            cause = ("; binding before it: " + why) if why else ("; the first pose is out of reach" if k == 0
                                                                 else "")
            report.refuse(grid[k] - t0, f"tool-tip residual {1000 * res.position_error[k]:.1f} mm / "
                                        f"{res.rotation_error[k]:.3f} rad exceeds {1000 * tol_p:.1f} mm / "
                                        f"{tol_r:.3f} rad{cause}", name)
            continue
        viol = _limit_violation(res.q, res.command, limits, dt)
        if viol is not None:
            k, why = viol
            report.refuse(grid[k] - t0, why, name)
            continue
        q_all[name], cmd_all[name] = res.q, res.command
    if report.refusals:
        return report
    # 6. write
    if store is not None:
        report.episode = _write(store, cfg, cal=cal, take=take, grid=grid, t0=t0, q_all=q_all, cmd_all=cmd_all,
                                wrenches=wrenches, gripper_logs=gripper_logs, cameras=cameras, report=report,
                                attrs=attrs or {})
    report.status = "kept"
    return report


def _binding_text(active: list[str]) -> str:
    """['velocity:2', 'velocity:4', 'workspace box'] -> 'velocity limit on joints 2, 4; workspace box'."""
    joints: dict[str, set[int]] = {}
    other: set[str] = set()
    for a in active:
        kind, _, j = a.partition(":")
        if j.isdigit():
            joints.setdefault(kind, set()).add(int(j))
        else:
            other.add(a)
    parts = [f"{kind} limit on joint(s) {', '.join(str(j) for j in sorted(js))}" for kind, js in sorted(joints.items())]
    return "; ".join(parts + sorted(other))


def _limit_violation(q: np.ndarray, cmd: np.ndarray, lim: Any, dt: float) -> tuple[int, str] | None:
    tol = 1e-6
    below = np.flatnonzero(np.any(q < lim.q_min - tol, axis=1) | np.any(q > lim.q_max + tol, axis=1))
    if below.size:
        k = int(below[0])
        j = int(np.argmax(np.maximum(lim.q_min - q[k], q[k] - lim.q_max)))
        return k, f"joint {j + 1} at {q[k, j]:.4f} rad leaves its limits [{lim.q_min[j]:.4f}, {lim.q_max[j]:.4f}]"
    fast = np.flatnonzero(np.any(np.abs(cmd) > lim.qd_max * (1 + 1e-6) + tol, axis=1))
    if fast.size:
        k = int(fast[0])
        j = int(np.argmax(np.abs(cmd[k]) / lim.qd_max))
        return k, f"joint {j + 1} velocity {cmd[k, j]:.3f} rad/s exceeds {lim.qd_max[j]:.3f} rad/s"
    acc = np.diff(np.vstack([np.zeros((1, cmd.shape[1])), cmd]), axis=0)[:-1] / dt
    hard = np.flatnonzero(np.any(np.abs(acc) > lim.qdd_max * (1 + 1e-3) + 1e-3, axis=1))
    if hard.size:
        k = int(hard[0])
        j = int(np.argmax(np.abs(acc[k]) / lim.qdd_max))
        return k, f"joint {j + 1} acceleration {acc[k, j]:.2f} rad/s^2 exceeds {lim.qdd_max[j]:.2f} rad/s^2"
    return None


def _write(store: Any, cfg: CellConfig, *, cal: MocapCalibration, take: MotiveTake, grid: np.ndarray, t0: float,
           q_all: Mapping[str, np.ndarray], cmd_all: Mapping[str, np.ndarray],
           wrenches: Mapping[str, dict[str, np.ndarray]], gripper_logs: Mapping[str, dict[str, np.ndarray]],
           cameras: Mapping[str, tuple[np.ndarray, np.ndarray]], report: ImportReport, attrs: Mapping[str, Any]
           ) -> str:
    from dpaftg_ctrl.recording import to_json

    robot_order = [r.name for r in cfg.robots]
    sensors = [s.name for s in cfg.force_sensors]
    grippers = [g for g in cfg.grippers]
    cams = [c.name for c in cfg.cameras if c.name in cameras]
    n = len(grid)
    dt = 1.0 / cfg.rates.control_hz
    q = np.concatenate([q_all[r] for r in robot_order], axis=1)
    cmd = np.concatenate([cmd_all[r] for r in robot_order], axis=1)
    qd = np.vstack([np.zeros((1, q.shape[1])), np.diff(q, axis=0) / dt])
    widths: dict[str, np.ndarray] = {}
    gforce: dict[str, np.ndarray] = {}
    for g in grippers:
        log = gripper_logs.get(g.name)
        if log is not None:
            widths[g.name] = np.interp(grid, log["t"], log["width"])
            gforce[g.name] = np.interp(grid, log["t"], log["force"]) if "force" in log else np.zeros(n)
            report.streams[f"gripper/{g.name}"] = "from its log"
        else:
            widths[g.name] = np.full(n, float(cal.gripper_width.get(g.name, g.max_width)))
            gforce[g.name] = np.zeros(n)
            report.streams[f"gripper/{g.name}"] = ("constant width from the calibration file"
                                                   if g.name in cal.gripper_width else
                                                   "no log: held at max_width")
    held = {}
    for s in sensors:
        w = wrenches[s]
        vec = np.column_stack([w[c] for c in ("fx", "fy", "fz", "tx", "ty", "tz")])
        idx = np.clip(np.searchsorted(w["t"], grid, side="right") - 1, 0, len(w["t"]) - 1)
        held[s] = vec[idx]
    ep_attrs = {
        "cell": cfg.name, "policy": "mocap", "seed": 0, "shape": attrs.get("shape", ""),
        "robot_order": robot_order, "dofs": [q_all[r].shape[1] for r in robot_order],
        "force_sensor_order": sensors, "camera_order": cams, "gripper_order": [g.name for g in grippers],
        "control_hz": cfg.rates.control_hz, "planner_hz": cfg.rates.planner_hz, "hidden": {},
        "phase_names": [], "source": "mocap", "operator": attrs.get("operator", ""),
        "notes": attrs.get("notes", ""), "mocap_file": take.file, "mocap_rate_hz": take.rate_hz,
        "clock_origin_host_s": float(t0),
    }
    writer = store.create_episode(ep_attrs)
    with writer:
        for k in range(n):
            writer.append("control", float(grid[k] - t0), action=cmd[k], command=cmd[k],
                          gripper_cmd=np.array([widths[g.name][k] for g in grippers]), q=q[k], qd=qd[k],
                          wrench=(np.concatenate([held[s][k] for s in sensors]) if sensors else np.zeros(0)),
                          phase=-1, skill=-1)
            for g in grippers:
                writer.append(f"gripper/{g.name}", float(grid[k] - t0), width=widths[g.name][k],
                              force=gforce[g.name][k], grasped=False)
        for s in sensors:
            w = wrenches[s]
            keep = np.flatnonzero((w["t"] >= grid[0]) & (w["t"] <= grid[-1]))
            for k in keep:
                writer.append(f"wrench/{s}", float(w["t"][k] - t0),
                              force=np.array([w["fx"][k], w["fy"][k], w["fz"][k]]),
                              torque=np.array([w["tx"][k], w["ty"][k], w["tz"][k]]))
            rate = (len(keep) - 1) / (w["t"][keep[-1]] - w["t"][keep[0]]) if len(keep) > 1 else 0.0
            report.streams[f"wrench/{s}"] = f"{len(keep)} samples, {rate:.1f} Hz (native)"
        for c in cams:
            t_c, color = cameras[c]
            keep = np.flatnonzero((t_c >= grid[0]) & (t_c <= grid[-1]))
            for k in keep:
                writer.append(f"camera/{c}", float(t_c[k] - t0), color=color[k])
            report.streams[f"camera/{c}"] = f"{len(keep)} frames"
        report.streams["control"] = f"{n} rows at {cfg.rates.control_hz:g} Hz"
        writer.set_attrs(mocap=to_json({"faults": report.faults, "alignment": report.alignment, "ik": report.ik,
                                        "streams": report.streams}))
    return writer.name


def track_faults_text(faults: list[dict[str, Any]]) -> list[str]:
    return [str(TrackFault(**f)) for f in faults]
