"""Issue 15's acceptance for the MoCap import: synthetic Motive exports made from simulated expert episodes.

A short expert demonstration is recorded with the simulated cell (``dpaftg collect``). Its tool poses along the
measured joints come from the simulator's own kinematics (PyBullet, not the Pinocchio model the import solves
with), are observed as five markers per tool with 0.2 mm noise at 120 Hz, with a 6-frame gap, a one-frame
3.7 cm outlier and a 9-frame swap of two markers, and written in Motive's CSV layout; the episode's F/T (1020 Hz),
gripper and camera streams become the logs, on a host clock 1000 s ahead. The import must give back the
simulated joints, report the faults, and its episodes must train through ``dpaftg train`` unchanged.
"""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.mocap.synthetic import take_from_episode
from dpaftg_ctrl.recording import EpisodeStore
from dpaftg_ctrl.robot_model import RobotModel

CELL = "configs/cells/sim_pair.yaml"
# stated tolerances against the simulated episode (measured: joints 0.004 rad RMS / 0.023 rad max, tool tip
# 0.41 mm RMS / 1.2 mm max, tool rotation 0.007 rad max; the expert's posture is the IK's, so the redundancy
# resolves as the expert's arm did)
JOINT_RMS_RAD, JOINT_MAX_RAD = 0.02, 0.06
TIP_RMS_M, TIP_MAX_M = 0.0008, 0.002
ROT_MAX_RAD = 0.015
ACTION_RMS = 0.08  # rad/s, the imported commands against the simulated joint velocities
TRAIN = """
policy: dpaftg
data: {horizon: 12, history_steps: 12, window_stride: 6, val_fraction: 0.25, image_size: [16, 16]}
vqvae: {codebook_size: 8, latent_dim: 4, encoder_channels: 8, hidden_dim: 16, head_hidden: 16,
        train: {epochs: 1, batch_size: 32}}
planner: {unet_channels: [16, 32], step_embed_dim: 8, image_feature_dim: 4, force_feature_dim: 4,
          force_channels: 4, train_steps: 20, ddim_steps: 4, train: {epochs: 1, batch_size: 16}}
motion: {train: {epochs: 1, batch_size: 32}}
"""


def _import(take, out, report=None) -> int:
    args = ["import", "mocap", "--cell", CELL, "--calibration", str(take.calibration), "--tracks", str(take.tracks),
            "--wrench", str(take.wrench), "--gripper", str(take.gripper), "--cameras", str(take.cameras),
            "--out", str(out), "--shape", "square", "--operator", "sim-expert"]
    return main(args + (["--report", str(report)] if report else []))


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    d = tmp_path_factory.mktemp("mocap_sim")
    assert main(["collect", "--cell", CELL, "--shapes", "square", "--episodes-per-shape", "1", "--max-duration",
                 "4", "--out", str(d / "expert"), "--quiet"]) == 0
    episode = EpisodeStore(d / "expert", mode="r").read("episode_000000")
    cell = load_cell_config(CELL)
    take = take_from_episode(episode, cell, d / "take", seed=1)
    code = _import(take, d / "store", d / "report.json")
    return d, episode, cell, take, code


def test_the_export_is_motives_layout_with_the_faults(sim):
    _, episode, _, take, _ = sim
    lines = take.tracks.read_text().splitlines()
    assert lines[0].startswith("Format Version,1.23,Take Name,synthetic,") and lines[1] == ""
    assert lines[2].startswith(",Type,Rigid Body,") and lines[6].startswith("Frame,Time (Seconds),X,Y,Z,W,")
    a, b = take.frames["gap"]
    assert ",,,,,,,," in lines[7 + a] and b - a == 5
    # the truth is the simulated episode's joints, on the MoCap frames
    ctrl = episode["control"]
    np.testing.assert_allclose(take.q["chisel_arm"][0], ctrl["q"][0, :7])
    assert len(take.t_host) == pytest.approx((ctrl["t"][-1] - ctrl["t"][0]) * 120, abs=1.5)


def test_import_recovers_the_simulated_joints_within_the_stated_tolerances(sim):
    d, episode, cell, _, code = sim
    assert code == 0
    report = json.loads((d / "report.json").read_text())
    assert report["status"] == "kept"
    imported = EpisodeStore(d / "store", mode="r").read(report["episode"])
    ctrl, truth = imported["control"], episode["control"]
    # the imported grid on the simulation's clock: host = simulation + 1000 s
    t_sim = ctrl["t"] + imported.attrs["clock_origin_host_s"] - 1000.0
    assert t_sim[0] >= truth["t"][0] - 1e-9 and t_sim[-1] <= truth["t"][-1] + 1e-9
    q_true = np.column_stack([np.interp(t_sim, truth["t"], truth["q"][:, j]) for j in range(14)])
    err = ctrl["q"] - q_true
    assert np.sqrt(np.mean(err ** 2)) < JOINT_RMS_RAD and np.abs(err).max() < JOINT_MAX_RAD
    for i, arm in enumerate(("chisel_arm", "gripper_arm")):
        rcfg = cell.robot(arm)
        model = RobotModel(rcfg.base_pose.matrix(), name=rcfg.model)
        tip, rot = [], []
        for k in range(len(t_sim)):
            est = model.forward(ctrl["q"][k, 7 * i:7 * i + 7], rcfg.tool_frame)
            true = model.forward(q_true[k, 7 * i:7 * i + 7], rcfg.tool_frame)
            tip.append(np.linalg.norm(est[:3, 3] - true[:3, 3]))
            rot.append(np.linalg.norm(pin.log3(est[:3, :3].T @ true[:3, :3])))
        tip = np.array(tip)
        assert tip.max() < TIP_MAX_M and np.sqrt(np.mean(tip ** 2)) < TIP_RMS_M, (arm, tip.max())
        assert max(rot) < ROT_MAX_RAD, (arm, max(rot))
    qd_true = np.column_stack([np.interp(t_sim, truth["t"], np.gradient(truth["q"][:, j], truth["t"]))
                               for j in range(14)])
    assert np.sqrt(np.mean((ctrl["action"] - qd_true) ** 2)) < ACTION_RMS
    # the simulated cell's shield limits hold for the imported commands (0.8 of the velocity limits, 10 rad/s^2)
    assert np.all(np.abs(ctrl["action"]) <= np.tile(RobotModel().limits.qd_max * 0.8, 2) + 1e-9)
    assert np.abs(np.diff(ctrl["action"][:-1], axis=0) * 60).max() <= 10.0 + 1e-6
    # the episode's own streams came through: F/T at its native 1020 Hz, gripper width, all four cameras
    w = imported["wrench/chisel_ft"]
    assert np.median(np.diff(w["t"])) == pytest.approx(1 / 1020, rel=1e-3)
    src = episode["wrench/chisel_ft"]
    k = int(np.argmin(np.abs(src["t"] - (w["t"][10] + imported.attrs["clock_origin_host_s"] - 1000.0))))
    np.testing.assert_allclose(w["force"][10], src["force"][k], atol=1e-5)
    assert imported.attrs["camera_order"] == episode.attrs["camera_order"]
    g = imported["gripper/gripper"]
    np.testing.assert_allclose(g["width"], np.interp(t_sim, episode["gripper/gripper"]["t"],
                                                     episode["gripper/gripper"]["width"]), atol=1e-5)


def test_the_faults_are_reported_at_their_times(sim):
    d, _, _, take, _ = sim
    report = json.loads((d / "report.json").read_text())
    by_kind = {f["kind"]: f for f in report["faults"]}
    assert set(by_kind) == {"gap", "marker_swap", "outlier"}
    for kind, name, body, action in (("gap", "gap", "chisel", "interpolated"),
                                     ("marker_swap", "swap", "gripper", "re-solved"),
                                     ("outlier", "outlier", "chisel", "re-solved")):
        f = by_kind[kind]
        a, b = take.frames[name]
        assert f["body"] == body and f["action"] == action and f["frames"] == b - a + 1, f
        assert f["t_start"] == pytest.approx(a / 120.0, abs=1e-6)
    assert "Marker2<->Marker4" in by_kind["marker_swap"]["detail"]


def test_imported_episodes_train_with_dpaftg_train_unchanged(sim, tmp_path, capsys):
    d, episode, cell, _, _ = sim
    # a second take of the same demonstration (other noise, no faults) appended to the store
    take = take_from_episode(episode, cell, tmp_path / "take2", seed=2, gap=False, swap=False, outlier=False)
    assert _import(take, d / "store") == 0
    assert len(EpisodeStore(d / "store", mode="r")) == 2
    (tmp_path / "p.yaml").write_text(TRAIN)
    capsys.readouterr()
    assert main(["train", "--config", str(tmp_path / "p.yaml"), "--data", str(d / "store"), "--out",
                 str(tmp_path / "model"), "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["stages_done"] == ["vqvae", "planner", "motion"]
    assert (tmp_path / "model" / "model.safetensors").is_file()


def test_a_long_gap_in_a_simulated_take_refuses_the_episode(sim, tmp_path, capsys):
    _, episode, cell, _, _ = sim
    take = take_from_episode(episode, cell, tmp_path / "take", seed=3, long_gap=True)
    assert _import(take, tmp_path / "store") == 3
    a, _ = take.frames["long_gap"]
    err = capsys.readouterr().err
    assert f"REFUSED at t={a / 120.0:.3f} s: chisel_arm:" in err and "lost for" in err
    assert EpisodeStore(tmp_path / "store", mode="r").episodes(include_incomplete=True) == []


def test_a_c3d_file_of_the_same_take_imports_through_the_c3d_reader(sim, tmp_path, capsys):
    pytest.importorskip("c3d")
    _, episode, cell, _, _ = sim
    take = take_from_episode(episode, cell, tmp_path / "take", seed=4, c3d=True)
    assert take.tracks.suffix == ".c3d" and set(take.frames) == {"gap", "swap"}  # markers only: no Motive pose
    assert _import(take, tmp_path / "store", tmp_path / "r.json") == 0
    report = json.loads((tmp_path / "r.json").read_text())
    kinds = {(f["kind"], f["body"]) for f in report["faults"]}
    assert kinds == {("gap", "chisel"), ("marker_swap", "gripper")}
    imported = EpisodeStore(tmp_path / "store", mode="r").read(report["episode"])
    truth = episode["control"]
    t_sim = imported["control"]["t"] + imported.attrs["clock_origin_host_s"] - 1000.0
    q_true = np.column_stack([np.interp(t_sim, truth["t"], truth["q"][:, j]) for j in range(14)])
    err = imported["control"]["q"] - q_true
    assert np.sqrt(np.mean(err ** 2)) < JOINT_RMS_RAD and np.abs(err).max() < JOINT_MAX_RAD
    # without the marker layouts a C3D file cannot give rigid bodies: refused with the calibration's line
    text = take.calibration.read_text()
    start = text.index("markers: {")
    take.calibration.write_text(text[:start] + text[text.index("}, ", start) + 3:])
    capsys.readouterr()
    assert _import(take, tmp_path / "store2") == 2
    assert "calibration.yaml:4: arms.chisel_arm: a C3D file holds markers only" in capsys.readouterr().err
