"""Synthetic MoCap takes with a known truth: for tests and the worked examples of docs/mocap.md.

Two sources of truth: ``make_take``, a smooth joint trajectory of both arms of a cell (tool poses by the
Pinocchio model), and ``take_from_episode``, a recorded episode -- a simulated expert demonstration of
``dpaftg collect`` -- whose tool poses come from the simulator's own kinematics (PyBullet) along its measured
joints. Either way five markers per tool in a fixed layout are placed, observed with noise in the MoCap frame,
and the rigid-body pose is solved from them (Kabsch), as Motive does. Faults can be injected: a short gap, a
marker swap (the rigid body then solved from the swapped labels, as Motive would), a one-frame outlier, a long
gap. The F/T, gripper and camera logs are written on a host clock that is ``offset_s`` ahead of the MoCap
clock (synthetic ones for ``make_take``, the episode's own streams for ``take_from_episode``).

    python -m dpaftg_ctrl.mocap.synthetic OUT_DIR [--cell configs/cells/lab_iiwa_pair.yaml]
    python -m dpaftg_ctrl.mocap.synthetic OUT_DIR --cell configs/cells/sim_pair.yaml --episode STORE[:NAME]
"""

from __future__ import annotations

import argparse
import csv
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dpaftg_ctrl.mocap.motive import RigidBodyTrack, write_motive_csv
from dpaftg_ctrl.mocap.tracks import kabsch, matrix_to_quat

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig

__all__ = ["CALIBRATION", "POSTURE", "SyntheticTake", "make_take", "take_from_episode", "write_logs", "write_tracks"]

# the simulator's forward kinematics, reached by name (the core never imports a driver)
SIM_KINEMATICS = "dpaftg_ctrl.drivers.sim.kinematics:link_poses"

POSTURE = (0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0)
MOCAP_TO_WORLD = ((0.5, 0.0, 0.0), (1.5707963267948966, 0.0, 0.0))  # Motive's y-up frame to the cell's z-up
BODY_TO_TOOL = {"chisel_arm": ((0.01, -0.02, 0.15), (0.1, 0.0, 0.2)),
                "gripper_arm": ((0.0, 0.015, 0.11), (0.0, -0.1, 0.0))}
BODIES = {"chisel_arm": "chisel", "gripper_arm": "gripper"}
LAYOUT = np.array([[0.0, 0.0, 0.0], [0.06, 0.0, 0.01], [0.0, 0.045, 0.0], [-0.035, -0.02, 0.015],
                   [0.02, -0.05, -0.01]])

def _arm_line(arm: str) -> str:
    xyz, rpy = BODY_TO_TOOL[arm]
    return f"  {arm}: {{rigid_body: {BODIES[arm]}, body_to_tool: {{xyz: {list(xyz)}, rpy: {list(rpy)}}}}}\n"


CALIBRATION = f"""\
# MoCap calibration of the synthetic take (dpaftg_ctrl.mocap.synthetic)
mocap_to_world: {{xyz: {list(MOCAP_TO_WORLD[0])}, rpy: {list(MOCAP_TO_WORLD[1])}}}
arms:
{_arm_line("chisel_arm")}{_arm_line("gripper_arm")}posture:
  chisel_arm: {list(POSTURE)}
  gripper_arm: {list(POSTURE)}
clock: {{method: offset, offset_s: OFFSET}}
"""


@dataclass
class SyntheticTake:
    tracks: Path
    wrench: Path
    gripper: Path | None
    cameras: Path
    calibration: Path
    t_host: np.ndarray  # truth time grid on the host clock (the MoCap frames)
    q: dict[str, np.ndarray]  # truth joints per arm at t_host
    tool: dict[str, np.ndarray]  # truth world tool poses (N, 4, 4)
    offset_s: float
    frames: dict[str, tuple[int, int]]  # injected faults: name -> (first frame, last frame)


def truth_q(t: np.ndarray, arm: int, speed: float = 1.0) -> np.ndarray:
    """A smooth joint trajectory around POSTURE (amplitudes 0.12-0.2 rad, 0.15-0.4 Hz), starting at rest in
    POSTURE (the motion fades in over the first second, as a demonstration starts from a still tool)."""
    amp = np.array([0.2, 0.12, 0.15, 0.15, 0.2, 0.15, 0.2])
    freq = np.array([0.15, 0.25, 0.2, 0.3, 0.35, 0.4, 0.22]) * speed
    phase = np.arange(7) * 0.7 + arm
    u = np.clip(t / 1.0, 0.0, 1.0)[:, None]
    ramp = u * u * (3 - 2 * u)
    return np.asarray(POSTURE) + ramp * amp * np.sin(2 * np.pi * freq * t[:, None] + phase)


def make_take(out: str | Path, cell_path: str | Path = "configs/cells/lab_iiwa_pair.yaml", *, duration: float = 6.0,
              rate_hz: float = 120.0, seed: int = 0, noise_m: float = 2e-4, offset_s: float = 1000.0,
              gap: bool = True, swap: bool = True, outlier: bool = True, long_gap: bool = False,
              speed: float = 1.0, markers: bool = True, mocap_to_world: tuple | None = None) -> SyntheticTake:
    """A take of both arms on the known joint trajectory ``truth_q``, tool poses by the Pinocchio model."""
    from dpaftg_ctrl.config import load_cell_config

    cfg = load_cell_config(cell_path)
    rng = np.random.default_rng(seed)
    n = round(duration * rate_hz) + 1
    t = np.arange(n) / rate_hz
    q_truth: dict[str, np.ndarray] = {}
    tools: dict[str, np.ndarray] = {}
    for i, arm in enumerate(("chisel_arm", "gripper_arm")):
        rcfg = cfg.robot(arm)
        model = rcfg.robot_model()
        q_truth[arm] = truth_q(t, i, speed)
        tools[arm] = np.stack([model.forward(qk, rcfg.tool_frame) for qk in q_truth[arm]])
    out = Path(out)
    frames = write_tracks(out / "take.csv", t, tools, rng, rate_hz=rate_hz, noise_m=noise_m, gap=gap, swap=swap,
                          outlier=outlier, long_gap=long_gap, markers=markers)
    # F/T log: 1 kHz on the host clock, a slow force profile plus noise
    t_ft = offset_s - 0.2 + np.arange(int((duration + 0.4) * 1000)) / 1000.0
    s = t_ft - offset_s
    force = np.column_stack([2 * np.sin(s), -1 + 0.5 * np.cos(2 * s), -5 - 10 * np.clip(np.sin(0.8 * s), 0, None)])
    torque = 0.02 * force[:, [1, 2, 0]]
    t_g = offset_s + np.arange(int(duration * 100)) / 100.0
    t_c = offset_s + np.arange(int(duration * 10)) / 10.0
    color = rng.integers(0, 255, (len(t_c), 24, 32, 3), dtype=np.uint8)
    logs = write_logs(out, (t_ft, force + rng.normal(0, 0.05, force.shape), torque),
                      (t_g, 0.04 + 0.03 * np.cos(t_g - offset_s), np.zeros_like(t_g)), {"global_left": (t_c, color)},
                      offset_s, mocap_to_world=mocap_to_world)
    return SyntheticTake(out / "take.csv", *logs, t + offset_s, q_truth, tools, offset_s, frames)


def take_from_episode(episode: Any, cfg: CellConfig, out: str | Path, *, rate_hz: float = 120.0, seed: int = 0,
                      noise_m: float = 2e-4, host_offset_s: float = 1000.0, gap: bool = True, swap: bool = True,
                      outlier: bool = True, long_gap: bool = False, markers: bool = True,
                      c3d: bool = False) -> SyntheticTake:
    """A take of a recorded episode (a simulated expert demonstration): the tool poses along its measured joints
    from the simulator's own kinematics (PyBullet, not the Pinocchio model the import solves with), observed
    as five noisy markers per tool with the faults above; its F/T, gripper and camera streams as the logs.

    Clocks: the MoCap clock starts at the episode's first control tick; the host clock is the episode's
    clock plus ``host_offset_s``. The truth (``q``, ``tool``) is on the MoCap frames (joints interpolated
    linearly between the control ticks). ``c3d``: the markers as a C3D file (``take.c3d``; the calibration
    file then gives the marker layouts), instead of the Motive CSV."""
    from dpaftg_ctrl.refs import resolve

    link_poses = resolve(SIM_KINEMATICS)
    rng = np.random.default_rng(seed)
    ctrl = episode["control"]
    t_ep = np.asarray(ctrl["t"], dtype=np.float64)
    n = int(np.floor((t_ep[-1] - t_ep[0]) * rate_hz + 1e-9)) + 1
    t = np.arange(n) / rate_hz  # MoCap clock
    order = list(episode.attrs["robot_order"])
    dofs = list(episode.attrs["dofs"])
    q_truth: dict[str, np.ndarray] = {}
    tools: dict[str, np.ndarray] = {}
    col = 0
    for arm, dof in zip(order, dofs, strict=True):
        q = ctrl["q"][:, col:col + dof]
        col += dof
        if arm not in BODIES:
            continue
        rcfg = cfg.robot(arm)
        q_truth[arm] = np.column_stack([np.interp(t + t_ep[0], t_ep, q[:, j]) for j in range(dof)])
        tools[arm] = link_poses(rcfg.base_pose.matrix(), q_truth[arm], rcfg.tool_frame, rcfg.model)
    out = Path(out)
    tracks = out / ("take.c3d" if c3d else "take.csv")
    frames = write_tracks(tracks, t, tools, rng, rate_hz=rate_hz, noise_m=noise_m, gap=gap, swap=swap,
                          outlier=outlier, long_gap=long_gap, markers=markers or c3d)
    offset_s = host_offset_s + float(t_ep[0])  # t_host = t_mocap + offset_s
    sensors = list(episode.attrs.get("force_sensor_order", []))
    w = episode[f"wrench/{sensors[0]}"]
    grippers = list(episode.attrs.get("gripper_order", []))
    g = episode[f"gripper/{grippers[0]}"] if grippers else None
    cams = {c: (episode[f"camera/{c}"]["t"] + host_offset_s, episode[f"camera/{c}"]["color"])
            for c in episode.attrs.get("camera_order", []) if f"camera/{c}" in episode}
    logs = write_logs(out, (w["t"] + host_offset_s, w["force"], w["torque"]),
                      None if g is None else (g["t"] + host_offset_s, g["width"], g["force"]), cams, offset_s,
                      layouts=c3d)
    return SyntheticTake(tracks, *logs, t + offset_s, q_truth, tools, offset_s, frames)


def write_tracks(path: Path, t: np.ndarray, tools: dict[str, np.ndarray], rng: np.random.Generator, *,
                 rate_hz: float, noise_m: float, gap: bool, swap: bool, outlier: bool, long_gap: bool,
                 markers: bool) -> dict[str, tuple[int, int]]:
    """The Motive CSV of world tool poses ``tools`` (arm -> (N, 4, 4)): five markers per tool in LAYOUT,
    observed with ``noise_m`` in the MoCap frame, the rigid body solved from them (Kabsch) as Motive does, and
    the faults injected (a 6-frame gap, a one-frame 3.7 cm outlier and a 0.3 s gap on the chisel; a 9-frame
    swap of two markers on the gripper, the body then solved from the swapped labels). Returns the faults'
    frames: name -> (first, last)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    mocap_world = np.linalg.inv(pose_matrix_(MOCAP_TO_WORLD))
    n = len(t)
    frames: dict[str, tuple[int, int]] = {}
    bodies: list[RigidBodyTrack] = []
    for arm in ("chisel_arm", "gripper_arm"):
        tool = tools[arm]
        body_tool = pose_matrix_(BODY_TO_TOOL[arm])
        body = mocap_world @ tool @ np.linalg.inv(body_tool)
        obs = (np.einsum("nij,mj->nmi", body[:, :3, :3], LAYOUT) + body[:, None, :3, 3]
               + rng.normal(0.0, noise_m, (n, len(LAYOUT), 3)))
        if swap and arm == "gripper_arm":
            a = n // 2
            frames["swap"] = (a, a + 8)
            obs[a:a + 9, [1, 3]] = obs[a:a + 9, [3, 1]]
        pos, quat, err = np.empty((n, 3)), np.empty((n, 4)), np.empty(n)
        for k in range(n):
            r, p, rms = kabsch(LAYOUT, obs[k])
            pos[k], quat[k], err[k] = p, matrix_to_quat(r), rms
        if arm == "chisel_arm":
            if gap:
                a = n // 3
                frames["gap"] = (a, a + 5)
                pos[a:a + 6] = quat[a:a + 6] = obs[a:a + 6] = err[a:a + 6] = np.nan
            if long_gap:
                a = (2 * n) // 3
                frames["long_gap"] = (a, a + int(0.3 * rate_hz))
                sl = slice(a, a + int(0.3 * rate_hz) + 1)
                pos[sl] = quat[sl] = obs[sl] = err[sl] = np.nan
            if outlier:
                a = n // 4
                frames["outlier"] = (a, a)
                pos[a] += np.array([0.03, -0.02, 0.01])
        labelled = {f"Marker{j + 1}": obs[:, j] for j in range(len(LAYOUT))} if markers else {}
        bodies.append(RigidBodyTrack(BODIES[arm], pos, quat, err, labelled))
    if path.suffix == ".c3d":  # markers only: the reader solves the bodies (the outlier, a Motive pose, is moot)
        from dpaftg_ctrl.mocap.c3d_file import write_c3d

        frames.pop("outlier", None)
        write_c3d(path, {f"{b.name}:{m}": v for b in bodies for m, v in b.markers.items()}, rate_hz=rate_hz)
    else:
        write_motive_csv(path, t, bodies, rate_hz=rate_hz, take_name="synthetic")
    return frames


def write_logs(out: Path, wrench: tuple[np.ndarray, np.ndarray, np.ndarray],
               gripper: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
               cameras: dict[str, tuple[np.ndarray, np.ndarray]], offset_s: float, *,
               mocap_to_world: tuple | None = None, layouts: bool = False) -> tuple[Path, Path | None, Path, Path]:
    """The F/T log (t, force, torque), gripper log (t, width, force), camera npz files and the calibration
    file; times on the host clock. Returns their paths (wrench, gripper, cameras dir, calibration)."""
    wrench_path = out / "wrench.csv"
    _write_csv(wrench_path, ["t", "fx", "fy", "fz", "tx", "ty", "tz"], np.column_stack(wrench))
    grip_path = None
    if gripper is not None:
        grip_path = out / "gripper.csv"
        _write_csv(grip_path, ["t", "width", "force"], np.column_stack(gripper))
    cams = out / "cameras"
    cams.mkdir(exist_ok=True)
    for name, (t_c, color) in cameras.items():
        np.savez(cams / f"{name}.npz", t=t_c, color=color)
    cal = out / "calibration.yaml"
    text = CALIBRATION.replace("OFFSET", repr(float(offset_s)))
    if layouts:  # the rigid bodies' marker layouts (needed to read a C3D file)
        marks = "{" + ", ".join(f"Marker{j + 1}: {[float(v) for v in p]}" for j, p in enumerate(LAYOUT)) + "}"
        for arm in BODY_TO_TOOL:
            text = text.replace(f"  {arm}: {{rigid_body: {BODIES[arm]}, ",
                                f"  {arm}: {{rigid_body: {BODIES[arm]}, markers: {marks}, ")
    if mocap_to_world is not None:  # a wrong calibration (tests)
        text = text.replace(f"mocap_to_world: {{xyz: {list(MOCAP_TO_WORLD[0])}",
                            f"mocap_to_world: {{xyz: {list(mocap_to_world)}")
    cal.write_text(text)
    return wrench_path, grip_path, cams, cal


def pose_matrix_(pose: tuple) -> np.ndarray:
    from dpaftg_ctrl.robot_model import pose_matrix

    return pose_matrix(*pose)


def _write_csv(path: Path, head: list[str], data: np.ndarray) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(head)
        for row in data:
            w.writerow([f"{v:.6f}" for v in row])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--cell", default="configs/cells/lab_iiwa_pair.yaml")
    p.add_argument("--duration", type=float, default=6.0)
    p.add_argument("--episode", help="STORE[:NAME]: a take of this recorded episode (default: its last one)")
    args = p.parse_args(argv)
    if args.episode:
        from dpaftg_ctrl.config import load_cell_config
        from dpaftg_ctrl.recording import EpisodeStore

        path, _, name = args.episode.partition(":")
        store = EpisodeStore(path, mode="r")
        episode = store.read(name or store.episodes()[-1])
        take = take_from_episode(episode, load_cell_config(args.cell), args.out)
    else:
        take = make_take(args.out, args.cell, duration=args.duration)
    print(f"wrote {take.tracks}, {take.wrench}, {take.gripper or '(no gripper log)'}, {take.cameras}/, "
          f"{take.calibration}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
