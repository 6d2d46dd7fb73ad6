"""Synthetic MoCap takes with a known truth: for tests and the worked example of docs/mocap.md.

A smooth joint trajectory of both arms of a cell gives the tool poses (forward kinematics); five markers per
tool in a fixed layout are placed, observed with noise in the MoCap frame, and the rigid-body pose is solved
from them (Kabsch), as Motive does. Faults can be injected: a short gap, a marker swap (the rigid body then
solved from the swapped labels, as Motive would), a one-frame outlier, a long gap. The F/T log (1 kHz),
gripper log (100 Hz) and a camera are written on a host clock that is ``offset_s`` ahead of the MoCap clock.

    python -m dpaftg_ctrl.mocap.synthetic OUT_DIR [--cell configs/cells/lab_iiwa_pair.yaml]
"""

from __future__ import annotations

import argparse
import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dpaftg_ctrl.mocap.motive import RigidBodyTrack, write_motive_csv
from dpaftg_ctrl.mocap.tracks import kabsch, matrix_to_quat

__all__ = ["CALIBRATION", "POSTURE", "SyntheticTake", "make_take"]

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
    gripper: Path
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
    from dpaftg_ctrl.config import load_cell_config
    from dpaftg_ctrl.robot_model import RobotModel, pose_matrix

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cell = load_cell_config(cell_path)
    rng = np.random.default_rng(seed)
    with_markers = markers
    n = round(duration * rate_hz) + 1
    t = np.arange(n) / rate_hz
    world_mocap = pose_matrix(*MOCAP_TO_WORLD)
    mocap_world = np.linalg.inv(world_mocap)
    bodies: list[RigidBodyTrack] = []
    q_truth: dict[str, np.ndarray] = {}
    tools: dict[str, np.ndarray] = {}
    frames: dict[str, tuple[int, int]] = {}
    for i, arm in enumerate(("chisel_arm", "gripper_arm")):
        rcfg = cell.robot(arm)
        model = RobotModel(rcfg.base_pose.matrix(), name=rcfg.model)
        q = truth_q(t, i, speed)
        q_truth[arm] = q
        body_tool = pose_matrix(*BODY_TO_TOOL[arm])
        tool = np.empty((n, 4, 4))
        pos = np.empty((n, 3))
        quat = np.empty((n, 4))
        markers = np.empty((n, len(LAYOUT), 3))
        for k in range(n):
            tool[k] = model.forward(q[k], rcfg.tool_frame)
            body = mocap_world @ tool[k] @ np.linalg.inv(body_tool)
            markers[k] = LAYOUT @ body[:3, :3].T + body[:3, 3] + rng.normal(0.0, noise_m, (len(LAYOUT), 3))
        tools[arm] = tool
        if swap and arm == "gripper_arm":
            a = n // 2
            frames["swap"] = (a, a + 8)
            markers[a:a + 9, [1, 3]] = markers[a:a + 9, [3, 1]]
        err = np.empty(n)
        for k in range(n):
            r, p, rms = kabsch(LAYOUT, markers[k])
            pos[k], quat[k], err[k] = p, matrix_to_quat(r), rms
        if arm == "chisel_arm":
            if gap:
                a = n // 3
                frames["gap"] = (a, a + 5)
                pos[a:a + 6] = quat[a:a + 6] = markers[a:a + 6] = err[a:a + 6] = np.nan
            if long_gap:
                a = (2 * n) // 3
                frames["long_gap"] = (a, a + int(0.3 * rate_hz))
                sl = slice(a, a + int(0.3 * rate_hz) + 1)
                pos[sl] = quat[sl] = markers[sl] = err[sl] = np.nan
            if outlier:
                a = n // 4
                frames["outlier"] = (a, a)
                pos[a] += np.array([0.03, -0.02, 0.01])
        labelled = {f"Marker{j + 1}": markers[:, j] for j in range(len(LAYOUT))} if with_markers else {}
        bodies.append(RigidBodyTrack(BODIES[arm], pos, quat, err, labelled))
    tracks = out / "take.csv"
    write_motive_csv(tracks, t, bodies, rate_hz=rate_hz, take_name="synthetic")
    # F/T log: 1 kHz on the host clock, a slow force profile plus noise
    t_ft = offset_s - 0.2 + np.arange(int((duration + 0.4) * 1000)) / 1000.0
    s = t_ft - offset_s
    force = np.column_stack([2 * np.sin(s), -1 + 0.5 * np.cos(2 * s), -5 - 10 * np.clip(np.sin(0.8 * s), 0, None)])
    torque = 0.02 * force[:, [1, 2, 0]]
    wrench = out / "wrench.csv"
    _write_csv(wrench, ["t", "fx", "fy", "fz", "tx", "ty", "tz"],
               np.column_stack([t_ft, force + rng.normal(0, 0.05, force.shape), torque]))
    t_g = offset_s + np.arange(int(duration * 100)) / 100.0
    gripper = out / "gripper.csv"
    _write_csv(gripper, ["t", "width", "force"],
               np.column_stack([t_g, 0.04 + 0.03 * np.cos(t_g - offset_s), np.zeros_like(t_g)]))
    cams = out / "cameras"
    cams.mkdir(exist_ok=True)
    t_c = offset_s + np.arange(int(duration * 10)) / 10.0
    color = rng.integers(0, 255, (len(t_c), 24, 32, 3), dtype=np.uint8)
    np.savez(cams / "global_left.npz", t=t_c, color=color)
    cal = out / "calibration.yaml"
    text = CALIBRATION.replace("OFFSET", repr(float(offset_s)))
    if mocap_to_world is not None:  # a wrong calibration (tests)
        text = text.replace(f"mocap_to_world: {{xyz: {list(MOCAP_TO_WORLD[0])}",
                            f"mocap_to_world: {{xyz: {list(mocap_to_world)}")
    cal.write_text(text)
    return SyntheticTake(tracks, wrench, gripper, cams, cal, t + offset_s, q_truth, tools, offset_s, frames)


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
    args = p.parse_args(argv)
    take = make_take(args.out, args.cell, duration=args.duration)
    print(f"wrote {take.tracks}, {take.wrench}, {take.gripper}, {take.cameras}/, {take.calibration}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
