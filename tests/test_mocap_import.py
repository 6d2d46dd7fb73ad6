"""MoCap demonstrations: Motive CSV layout, track faults, IK against a known joint truth, refusals, calibration.

The takes are synthetic (dpaftg_ctrl.mocap.synthetic): a known joint trajectory of both arms of the lab cell,
tool poses by forward kinematics, five noisy markers per tool (0.2 mm), the rigid body solved from them, a
short gap, a marker swap and a one-frame outlier, written in Motive's CSV layout.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.config import ConfigError
from dpaftg_ctrl.mocap import MotiveFormatError, parse_calibration, read_motive_csv
from dpaftg_ctrl.mocap.calibrate import fit_points, pivot_calibration
from dpaftg_ctrl.mocap.calibration import ClockAlignment
from dpaftg_ctrl.mocap.importer import estimate_tap_offset
from dpaftg_ctrl.mocap.synthetic import make_take, truth_q
from dpaftg_ctrl.mocap.tracks import matrix_to_quat
from dpaftg_ctrl.recording import EpisodeStore
from dpaftg_ctrl.robot_model import RobotModel, pose_matrix

CELL = "configs/cells/lab_iiwa_pair.yaml"
# stated tolerances (the joint one is loose on purpose: 7 joints for a 6-D tool pose, so the IK's null-space
# motion toward its posture differs from the truth's; the tool tip is what the import must get right)
TIP_MAX_M, TIP_RMS_M = 0.002, 0.0005
JOINT_RMS_RAD, JOINT_MAX_RAD = 0.06, 0.2


def _import(take, out: Path, report: Path | None = None, extra: list[str] | None = None) -> int:
    args = ["import", "mocap", "--cell", CELL, "--calibration", str(take.calibration), "--tracks",
            str(take.tracks), "--wrench", str(take.wrench), "--gripper", str(take.gripper), "--cameras",
            str(take.cameras), "--out", str(out), "--shape", "square", "--operator", "test"]
    if report is not None:
        args += ["--report", str(report)]
    return main(args + (extra or []))


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    d = tmp_path_factory.mktemp("mocap")
    take = make_take(d / "take", CELL, duration=6.0)
    code = _import(take, d / "store", d / "report.json")
    return take, d, code


def test_export_has_motives_header_rows(imported):
    take, _, _ = imported
    lines = take.tracks.read_text().splitlines()
    assert lines[0].startswith("Format Version,1.23,Take Name,synthetic,")
    assert "Rotation Type,Quaternion" in lines[0] and "Length Units,Meters" in lines[0]
    assert lines[1] == ""
    assert lines[2].startswith(",Type,Rigid Body,") and lines[3].startswith(",Name,chisel,")
    assert lines[4].startswith(",ID,") and lines[5].startswith(",,Rotation,Rotation,Rotation,Rotation,Position")
    assert lines[6].startswith("Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,")
    a, _ = take.frames["gap"]
    assert ",,,,,,,," in lines[7 + a]  # an untracked frame is empty cells
    parsed = read_motive_csv(take.tracks)
    assert parsed.rate_hz == 120.0 and sorted(parsed.rigid_bodies) == ["chisel", "gripper"]
    assert sorted(parsed.body("gripper").markers) == [f"Marker{i}" for i in range(1, 6)]
    assert not parsed.body("chisel").valid()[a]


def test_reader_converts_units_and_refuses_euler_with_its_line(tmp_path):
    text = ("Format Version,1.23,Rotation Type,Quaternion,Length Units,Millimeters,Coordinate Space,Global\n\n"
            ",Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body\n"
            ",Name,tool,tool,tool,tool,tool,tool,tool,tool\n,ID,1,1,1,1,1,1,1,1\n"
            ",,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error\n"
            "Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,\n0,0.0,0,0,0,1,100,200,300,0.1\n1,0.01,0,0,0,1,101,200,300,0.1\n")
    (tmp_path / "mm.csv").write_text(text)
    body = read_motive_csv(tmp_path / "mm.csv").body("tool")
    np.testing.assert_allclose(body.position[1], [0.101, 0.2, 0.3])
    (tmp_path / "euler.csv").write_text(text.replace("Quaternion", "XYZ"))
    with pytest.raises(MotiveFormatError, match=r"euler.csv:1: Rotation Type 'XYZ'"):
        read_motive_csv(tmp_path / "euler.csv")
    (tmp_path / "bad.csv").write_text(text.replace("1,0.01,0,0,0,1,101", "1,0.01,0,0,0,1,oops"))
    with pytest.raises(MotiveFormatError, match=r"bad.csv:9: not a number"):
        read_motive_csv(tmp_path / "bad.csv")


def test_import_recovers_the_joint_truth_and_reports_the_faults(imported):
    take, d, code = imported
    assert code == 0
    report = json.loads((d / "report.json").read_text())
    assert report["status"] == "kept" and report["refusals"] == []
    kinds = {(f["kind"], f["body"], f["action"]) for f in report["faults"]}
    assert ("gap", "chisel", "interpolated") in kinds
    assert ("marker_swap", "gripper", "re-solved") in kinds
    assert ("outlier", "chisel", "re-solved") in kinds
    swap = next(f for f in report["faults"] if f["kind"] == "marker_swap")
    a, b = take.frames["swap"]
    assert "Marker2<->Marker4" in swap["detail"] and swap["frames"] == b - a + 1
    assert swap["t_start"] == pytest.approx(a / 120.0, abs=1e-6)
    assert report["alignment"]["method"] == "offset"

    store = EpisodeStore(d / "store", mode="r")
    ep = store.read(report["episode"])
    assert ep.attrs["complete"] and ep.attrs["source"] == "mocap" and ep.attrs["shape"] == "square"
    ctrl = ep["control"]
    dt = 1 / 60
    np.testing.assert_allclose(np.diff(ctrl["t"]), dt, atol=1e-9)
    t_mocap = ctrl["t"] + ep.attrs["clock_origin_host_s"] - take.offset_s
    q_true = np.concatenate([truth_q(t_mocap, i) for i in range(2)], axis=1)
    err = ctrl["q"] - q_true
    assert np.sqrt(np.mean(err ** 2)) < JOINT_RMS_RAD and np.abs(err).max() < JOINT_MAX_RAD
    # the actions integrate to the joints (the command that takes the robot from q[k] to q[k+1])
    np.testing.assert_allclose(ctrl["q"][:-1] + dt * ctrl["action"][:-1], ctrl["q"][1:], atol=1e-9)
    np.testing.assert_array_equal(ctrl["action"], ctrl["command"])
    # tool tips of the recovered joints against the truth's
    from dpaftg_ctrl.config import load_cell_config

    cell = load_cell_config(CELL)
    tips = []
    for i, arm in enumerate(("chisel_arm", "gripper_arm")):
        rcfg = cell.robot(arm)
        model = RobotModel(rcfg.base_pose.matrix(), name=rcfg.model)
        for k in range(len(t_mocap)):
            est = model.forward(ctrl["q"][k, 7 * i:7 * i + 7], rcfg.tool_frame)[:3, 3]
            true = model.forward(q_true[k, 7 * i:7 * i + 7], rcfg.tool_frame)[:3, 3]
            tips.append(np.linalg.norm(est - true))
    tips = np.array(tips)
    assert tips.max() < TIP_MAX_M and np.sqrt(np.mean(tips ** 2)) < TIP_RMS_M
    # the shield's limits hold: velocity fraction 0.5 and 5 rad/s^2 of the lab cell
    qd_max = np.tile(RobotModel().limits.qd_max * 0.5, 2)
    assert np.all(np.abs(ctrl["action"]) <= qd_max + 1e-9)
    assert np.abs(np.diff(ctrl["action"][:-1], axis=0) / dt).max() <= 5.0 + 1e-6
    # streams: F/T at its native 1 kHz, gripper from its log, camera frames, all on the episode's clock
    w = ep["wrench/chisel_ft"]
    assert np.median(np.diff(w["t"])) == pytest.approx(1e-3, rel=1e-6) and len(w["t"]) > 5900
    g = ep["gripper/gripper"]
    np.testing.assert_allclose(g["width"], 0.04 + 0.03 * np.cos(t_mocap), atol=2e-4)
    np.testing.assert_allclose(ctrl["gripper_cmd"][:, 0], g["width"])
    cam = ep["camera/global_left"]
    assert cam["color"].shape[1:] == (24, 32, 3) and len(cam["t"]) >= 59
    assert ep.attrs["camera_order"] == ["global_left"]


def test_imported_episodes_load_as_training_data(imported):
    from dpaftg_ctrl.policies.data.episodes import load_episodes

    _, d, _ = imported
    spec, eps = load_episodes(d / "store", image_size=(16, 16))
    assert spec.robot_order == ("chisel_arm", "gripper_arm") and spec.action_dim == 14
    assert spec.force_sensor_order == ("chisel_ft",) and spec.gripper_order == ("gripper",)
    assert spec.camera_order == ("global_left",) and eps[0].frames["global_left"].shape[1:] == (16, 16, 3)


def test_outlier_without_markers_is_dropped_and_filled(tmp_path):
    take = make_take(tmp_path / "take", CELL, duration=3.0, markers=False, swap=False)
    assert _import(take, tmp_path / "store", tmp_path / "r.json") == 0
    faults = json.loads((tmp_path / "r.json").read_text())["faults"]
    a, _ = take.frames["outlier"]
    out = [f for f in faults if f["kind"] == "outlier"]
    assert len(out) == 1 and out[0]["action"] == "dropped" and out[0]["t_start"] == pytest.approx(a / 120.0)
    assert any(f["kind"] == "gap" and f["action"] == "interpolated" and f["t_start"] == out[0]["t_start"]
               for f in faults)


def test_long_gap_refuses_the_episode_with_time_and_reason(tmp_path, capsys):
    take = make_take(tmp_path / "take", CELL, duration=4.0, long_gap=True)
    assert _import(take, tmp_path / "store") == 3
    cap = capsys.readouterr()
    err = cap.err
    assert "track: chisel: gap at t=" in cap.out and "marker_swap" in cap.out
    a, _ = take.frames["long_gap"]
    assert f"REFUSED at t={a / 120.0:.3f} s: chisel_arm:" in err and "lost for" in err
    assert EpisodeStore(tmp_path / "store", mode="r").episodes(include_incomplete=True) == []


def test_motion_beyond_the_shields_limits_is_refused(tmp_path, capsys):
    take = make_take(tmp_path / "take", CELL, duration=3.0, speed=4.0)
    assert _import(take, tmp_path / "store") == 3
    err = capsys.readouterr().err
    assert "REFUSED at t=" in err and "tool-tip residual" in err
    assert "acceleration limit" in err or "velocity limit" in err


def test_track_outside_the_workspace_is_refused(tmp_path, capsys):
    take = make_take(tmp_path / "take", CELL, duration=2.0, mocap_to_world=(1.5, 0.0, 0.0))
    assert _import(take, tmp_path / "store") == 3
    assert "leaves the workspace box" in capsys.readouterr().err


def test_calibration_faults_name_file_line_and_key(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"cal.yaml:3: arms.chisel_arm.rigid_bdy: unknown key"):
        parse_calibration("mocap_to_world: {xyz: [0, 0, 0]}\narms:\n  chisel_arm: {rigid_bdy: chisel}\n",
                          "cal.yaml")
    take = make_take(tmp_path / "take", CELL, duration=1.0)
    text = take.calibration.read_text().replace("rigid_body: gripper", "rigid_body: grip")
    take.calibration.write_text(text)
    assert _import(take, tmp_path / "store") == 2
    err = capsys.readouterr().err
    assert "calibration.yaml:5: arms.gripper_arm.rigid_body: no rigid body 'grip'" in err


def test_pivot_calibration_recovers_the_tip(tmp_path, capsys):
    rng = np.random.default_rng(3)
    tip, centre = np.array([0.012, -0.021, 0.148]), np.array([0.3, 0.9, -0.2])
    n = 400
    rpy = rng.uniform(-0.5, 0.5, (n, 3))
    rot = np.stack([pose_matrix((0, 0, 0), r)[:3, :3] for r in rpy])
    pos = centre - rot @ tip + rng.normal(0, 2e-4, (n, 3))
    res = pivot_calibration(pos, np.stack([matrix_to_quat(r) for r in rot]))
    assert np.linalg.norm(res.tip_in_body - tip) < 5e-4 and np.linalg.norm(res.pivot_in_mocap - centre) < 5e-4
    assert res.residual_rms_m < 6e-4
    # through the CLI, from a Motive export of the pivot recording
    from dpaftg_ctrl.mocap import RigidBodyTrack, write_motive_csv

    quat = np.stack([matrix_to_quat(r) for r in rot])
    write_motive_csv(tmp_path / "pivot.csv", np.arange(n) / 120, [RigidBodyTrack("chisel", pos, quat)],
                     rate_hz=120)
    assert main(["calibrate", "mocap", "--pivot", str(tmp_path / "pivot.csv"), "--rigid-body", "chisel",
                 "--json", str(tmp_path / "c.json")]) == 0
    out = json.loads((tmp_path / "c.json").read_text())["pivot"]
    np.testing.assert_allclose(out["body_to_tool_xyz"], tip, atol=5e-4)
    assert "residual rms" in capsys.readouterr().out
    with pytest.raises(ValueError, match="turned by"):
        pivot_calibration(pos[:50] * 0 + centre, np.tile([0, 0, 0, 1.0], (50, 1)))


def test_touched_points_recover_mocap_to_world(tmp_path, capsys):
    rng = np.random.default_rng(4)
    truth = pose_matrix((0.5, -0.1, 0.02), (1.5708, 0.02, -0.03))
    world = np.array([[0.4, -0.3, 0.01], [0.8, -0.3, 0.01], [0.8, 0.3, 0.01], [0.4, 0.3, 0.2]])
    mocap = (world - truth[:3, 3]) @ truth[:3, :3] + rng.normal(0, 3e-4, world.shape)
    fit = fit_points(["a", "b", "c", "d"], world, mocap)
    assert np.abs(fit.world_from_mocap - truth).max() < 2e-3 and fit.residual_rms_m < 1e-3
    rows = ["name,world_x,world_y,world_z,mocap_x,mocap_y,mocap_z"]
    rows += [",".join([n, *map(str, w), *map(str, m)]) for n, w, m in zip("abcd", world, mocap, strict=True)]
    (tmp_path / "points.csv").write_text("\n".join(rows) + "\n")
    assert main(["calibrate", "mocap", "--points", str(tmp_path / "points.csv")]) == 0
    assert "mocap_to_world: {xyz:" in capsys.readouterr().out
    with pytest.raises(ValueError, match="at least 3"):
        fit_points(["a", "b"], world[:2], mocap[:2])


def test_tap_alignment_finds_the_clock_offset():
    rate = 120.0
    t = np.arange(int(8 * rate)) / rate
    taps = np.array([1.0, 3.2, 5.5, 7.0])
    pos = np.zeros((len(t), 3))
    z = 0.05
    for k in range(1, len(t)):  # the tip moves down at 0.2 m/s and stops dead at each tap, then rises
        before = taps[taps <= t[k]]
        since = t[k] - before[-1] if before.size else 1.0
        z = 0.05 - 0.2 * max(0.0, 0.25 - abs(since - 0.25)) if since < 0.5 else z
        nxt = taps[taps > t[k]]
        if nxt.size and nxt[0] - t[k] < 0.25:
            z = 0.2 * (nxt[0] - t[k])
        pos[k, 2] = z
    offset = 12.3456
    ft_t = offset + np.arange(8 * 1000) / 1000.0
    force = np.zeros((len(ft_t), 3))
    for tap in taps:
        force[(ft_t >= tap + offset) & (ft_t < tap + offset + 0.02), 2] = 25.0
    out = estimate_tap_offset(t, pos, ft_t, force, ClockAlignment(method="taps", offset_s=12.2, search_s=0.5))
    assert out["matched_taps"] == 4 and abs(out["offset_s"] - offset) < 1.5 / rate
    assert out["residual_s"] < 1.5 / rate
