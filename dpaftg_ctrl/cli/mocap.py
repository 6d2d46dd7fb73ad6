"""``dpaftg import mocap`` and ``dpaftg calibrate mocap``: demonstrations from motion capture (docs/mocap.md).

Exit status of ``import mocap``: 0 the episode was written, 3 it was refused (time and reason printed, nothing
written), 2 a file could not be used (file:line: reason).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _named(values: list[str] | None, names: list[str], what: str) -> dict[str, str]:
    """``FILE`` (for the only device of its kind) or ``NAME=FILE`` entries -> {name: file}."""
    out: dict[str, str] = {}
    for v in values or []:
        name, sep, file = v.partition("=")
        if not sep:
            if len(names) != 1:
                raise ValueError(f"--{what} {v}: the cell has {len(names)} {what} devices {names}; give NAME=FILE")
            name, file = names[0], v
        if name not in names:
            raise ValueError(f"--{what} {v}: no {what} device named '{name}' in the cell ({names})")
        out[name] = file
    return out


def cmd_import_mocap(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config import ConfigError, load_cell_config
    from dpaftg_ctrl.mocap import MotiveFormatError, load_calibration, read_motive_csv
    from dpaftg_ctrl.mocap.calibration import check_against_cell
    from dpaftg_ctrl.mocap.importer import LogError, import_take, read_camera_dir, read_table
    from dpaftg_ctrl.mocap.tracks import TrackFault
    from dpaftg_ctrl.recording import EpisodeStore

    try:
        cell = load_cell_config(args.cell, overrides=args.overrides)
        cal, src = load_calibration(args.calibration)
        check_against_cell(cal, src, cell)
        if Path(args.tracks).suffix.lower() == ".c3d":
            from dpaftg_ctrl.mocap.c3d_file import read_c3d

            missing = [arm for arm, spec in cal.arms.items() if not spec.markers]
            if missing:
                raise ConfigError([src.fault(("arms", missing[0]), "a C3D file holds markers only: give the rigid "
                                             "body's marker layout (markers: {LABEL: [x, y, z]}, m)")])
            take = read_c3d(args.tracks, {spec.rigid_body: spec.markers for spec in cal.arms.values()
                                          if spec.markers})
        else:
            take = read_motive_csv(args.tracks)
        for arm, spec in cal.arms.items():
            if spec.rigid_body not in take.rigid_bodies:
                raise ConfigError([src.fault(("arms", arm, "rigid_body"),
                                             f"no rigid body '{spec.rigid_body}' in {args.tracks} (has "
                                             f"{sorted(take.rigid_bodies)})")])
        wrench_files = _named(args.wrench, [s.name for s in cell.force_sensors], "wrench")
        wrenches = {n: read_table(f, ("fx", "fy", "fz", "tx", "ty", "tz")) for n, f in wrench_files.items()}
        grip_files = _named(args.gripper, [g.name for g in cell.grippers], "gripper")
        grippers = {n: read_table(f, ("width",)) for n, f in grip_files.items()}
        cameras = {}
        if args.cameras:
            cam_dir = Path(args.cameras)
            if not cam_dir.is_dir():
                raise LogError(f"{cam_dir}:0: --cameras must be a directory")
            for cam in cell.cameras:
                found = read_camera_dir(cam_dir, cam.name)
                if found is not None:
                    cameras[cam.name] = found
        store = EpisodeStore(args.out, mode="a")
        report = import_take(cell, cal, take, wrenches, gripper_logs=grippers, cameras=cameras, store=store,
                             attrs={"shape": args.shape or "", "operator": args.operator or "",
                                    "notes": args.notes or ""})
    except (ConfigError, MotiveFormatError, LogError, ValueError) as exc:
        print(f"dpaftg import mocap: {exc}", file=sys.stderr)
        return 2
    out = report.to_dict()
    if args.report:
        Path(args.report).write_text(json.dumps(out, indent=1))
    for f in report.faults:
        print(f"track: {TrackFault(**f)}")
    al = report.alignment
    if al:
        res = "not measured" if al.get("residual_s") is None else f"residual {1000 * al['residual_s']:.1f} ms"
        print(f"clock: {al['method']}, offset {al['offset_s']:.4f} s, {res}")
    for arm, info in report.ik.items():
        if "max_position_error_m" in info:
            print(f"ik {arm}: tool-tip residual max {1000 * info['max_position_error_m']:.2f} mm "
                  f"(rms {1000 * info['rms_position_error_m']:.2f} mm), rotation max "
                  f"{info['max_rotation_error_rad']:.4f} rad")
    if report.status != "kept":
        for r in report.refusals:
            arm = f" {r['arm']}:" if r.get("arm") else ""
            print(f"REFUSED at t={r['t']:.3f} s:{arm} {r['reason']}", file=sys.stderr)
        return 3
    print(f"{report.episode}: {report.duration_s:.2f} s -> {args.out} ({', '.join(sorted(report.streams))})")
    return 0


def cmd_calibrate_mocap(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.mocap import MotiveFormatError, read_motive_csv
    from dpaftg_ctrl.mocap.calibrate import fit_points, pivot_calibration, read_points

    if not args.pivot and not args.points:
        print("dpaftg calibrate mocap: give --pivot FILE --rigid-body NAME and/or --points FILE", file=sys.stderr)
        return 2
    result: dict[str, object] = {}
    try:
        if args.pivot:
            if not args.rigid_body:
                raise ValueError("--pivot needs --rigid-body NAME")
            take = read_motive_csv(args.pivot)
            body = take.body(args.rigid_body)
            piv = pivot_calibration(body.position, body.quat_xyzw)
            result["pivot"] = {"rigid_body": args.rigid_body, "body_to_tool_xyz": [round(v, 6) for v in
                                                                                  piv.tip_in_body.tolist()],
                               "pivot_in_mocap": piv.pivot_in_mocap.round(6).tolist(),
                               "residual_rms_m": piv.residual_rms_m, "residual_max_m": piv.residual_max_m,
                               "frames": piv.frames, "rotation_spread_rad": piv.rotation_spread_rad}
            print(f"pivot {args.rigid_body}: tip at {piv.tip_in_body.round(5).tolist()} m in the body frame, "
                  f"residual rms {1000 * piv.residual_rms_m:.2f} mm, max {1000 * piv.residual_max_m:.2f} mm "
                  f"({piv.frames} frames, turned {piv.rotation_spread_rad:.2f} rad)")
            print(f"  calibration file: arms.<arm>.body_to_tool.xyz: {piv.tip_in_body.round(6).tolist()}")
        if args.points:
            import numpy as np
            import pinocchio as pin

            names, world, mocap = read_points(args.points)
            fit = fit_points(names, world, mocap)
            rpy = np.asarray(pin.rpy.matrixToRpy(fit.world_from_mocap[:3, :3]))
            xyz = fit.world_from_mocap[:3, 3]
            result["mocap_to_world"] = {"xyz": xyz.round(6).tolist(), "rpy": rpy.round(6).tolist(),
                                        "residuals_m": fit.residuals_m, "residual_rms_m": fit.residual_rms_m}
            worst = max(fit.residuals_m.items(), key=lambda kv: kv[1])
            print(f"mocap_to_world: {{xyz: {xyz.round(6).tolist()}, rpy: {rpy.round(6).tolist()}}}; residual rms "
                  f"{1000 * fit.residual_rms_m:.2f} mm over {len(names)} points, worst {worst[0]} "
                  f"{1000 * worst[1]:.2f} mm")
    except (MotiveFormatError, ValueError, KeyError, OSError) as exc:
        print(f"dpaftg calibrate mocap: {exc}", file=sys.stderr)
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.cli import command_group
    from dpaftg_ctrl.config.overrides import add_set_argument

    isub = command_group(sub, "import", "read demonstrations from elsewhere into an episode store")
    m = isub.add_parser("mocap", help="MoCap tool tracks + F/T log -> an episode of the collect format")
    m.add_argument("--cell", required=True)
    m.add_argument("--calibration", required=True, help="MoCap calibration YAML (docs/mocap.md)")
    m.add_argument("--tracks", required=True, help="Motive CSV export of the take, or a C3D file (*.c3d)")
    m.add_argument("--wrench", action="append", required=True, help="F/T log CSV (t,fx,fy,fz,tx,ty,tz); "
                                                                     "NAME=FILE when the cell has several")
    m.add_argument("--gripper", action="append", help="gripper log CSV (t,width[,force]); NAME=FILE")
    m.add_argument("--cameras", help="directory of <camera>.npz (t, color) or <camera>/<t_ns>.png")
    m.add_argument("--out", required=True, help="episode store (created or appended to)")
    m.add_argument("--shape", default="")
    m.add_argument("--operator", default="")
    m.add_argument("--notes", default="")
    m.add_argument("--report", help="write the import report (faults, alignment, IK residuals) as JSON")
    add_set_argument(m)
    m.set_defaults(func=cmd_import_mocap)
    csub = command_group(sub, "calibrate", "calibrations from short recordings")
    c = csub.add_parser("mocap", help="pivot calibration of a tool tip; MoCap-to-world from touched points")
    c.add_argument("--pivot", help="Motive CSV of the pivot recording")
    c.add_argument("--rigid-body", help="the pivoted rigid body's name")
    c.add_argument("--points", help="CSV name,world_x,world_y,world_z,mocap_x,mocap_y,mocap_z (>= 3 rows)")
    c.add_argument("--json", help="also write the results as JSON")
    c.set_defaults(func=cmd_calibrate_mocap)

