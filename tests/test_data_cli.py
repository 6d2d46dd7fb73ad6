"""``dpaftg data info`` and ``dpaftg data plot`` on a small hand-made store: rates, gaps, incomplete episodes,
phases shaded, the camera strip drawn."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.recording import EpisodeStore


@pytest.fixture()
def store(tmp_path):
    s = EpisodeStore(tmp_path / "store", mode="w")
    w = s.create_episode({"robot_order": ["a"], "dofs": [2], "force_sensor_order": ["ft"], "camera_order": ["cam"],
                          "gripper_order": [], "control_hz": 60, "shape": "square", "source": "test",
                          "operator": "me", "phase_names": ["approach", "chiseling"]})
    for k in range(120):
        if 50 <= k < 60:  # a 10-tick gap in the control stream
            continue
        w.append("control", k / 60, q=np.array([np.sin(k / 20), 0.1]), action=np.zeros(2), command=np.zeros(2),
                 qd=np.zeros(2), gripper_cmd=np.zeros(0), wrench=np.zeros(6), phase=0 if k < 70 else 1, skill=-1)
    for k in range(2000):
        w.append("wrench/ft", k / 1000, force=np.array([np.sin(k / 50), 0.0, -1.0]), torque=np.zeros(3))
    for k in range(10):
        w.append("camera/cam", k / 5, color=np.full((12, 16, 3), 20 * k, dtype=np.uint8))
    # what dpaftg record keeps: per stream the samples a full capture queue dropped, the devices' counters
    w.close(recording={"streams": {"wrench/ft": {"rows": 2000, "overflow": 0},
                                   "camera/cam": {"rows": 10, "overflow": 3}},
                       "devices": {"cam": {"start": {"frames": 100}, "end": {"frames": 113}}}})
    w2 = s.create_episode({"robot_order": ["a"], "dofs": [2], "control_hz": 60})
    w2.append("joints/a", 0.0, q=np.zeros(2), device_t=10.0)
    w2.append("joints/a", 0.005, q=np.zeros(2), device_t=10.005)
    w2.flush()  # never closed: a crash mid-episode
    return tmp_path / "store"


def test_info_reports_episodes_rates_gaps_and_the_incomplete_one(store, tmp_path, capsys):
    out = tmp_path / "info.json"
    assert main(["data", "info", str(store), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2 episodes (1 complete, 1 incomplete)" in text and "shapes square" in text
    assert "episode_000001  INCOMPLETE" in text
    assert "recorded 10 of 13 delivered; 3 LOST (capture queue full)" in text
    info = json.loads(out.read_text())
    e0 = info["episode_info"][0]
    ctrl, ft, cam = e0["streams"]["control"], e0["streams"]["wrench/ft"], e0["streams"]["camera/cam"]
    assert ctrl["rows"] == 110 and ctrl["gaps"] == 1 and ctrl["longest_gap_s"] == pytest.approx(11 / 60)
    assert ctrl["gap_at_s"] == [pytest.approx(49 / 60, abs=1e-4)]
    assert ft["rate_hz"] == pytest.approx(1000.0) and ft["gaps"] == 0
    assert cam["rate_hz"] == pytest.approx(5.0) and e0["duration_s"] == pytest.approx(119 / 60)
    assert (cam["lost"], ft["lost"]) == (3, 0) and "LOST" not in text.split("wrench/ft")[1].split("\n")[0]
    assert info["episode_info"][1]["streams"]["joints/a"]["clock"] == "device"


def test_plot_writes_joints_wrench_with_phases_and_the_camera_strip(store, tmp_path, capsys):
    from matplotlib.image import imread

    out = tmp_path / "ep.png"
    assert main(["data", "plot", str(store), "--episode", "0", "--out", str(out), "--frames", "4"]) == 0
    assert "episode_000000 ->" in capsys.readouterr().out
    img = imread(out)
    assert img.shape[0] > 300 and img.shape[1] > 600
    # the phases' colours are in the picture (approach grey, chiseling orange)
    rgb = (img[..., :3] * 255).round().astype(int).reshape(-1, 3)
    for colour in ((0xdd, 0xdd, 0xdd), (0xff, 0xe0, 0xb0)):
        assert np.any(np.all(np.abs(rgb - colour) <= 2, axis=1)), colour
    assert main(["data", "plot", str(store), "--episode", "9"]) == 2  # bad input
    assert "no episode '9'" in capsys.readouterr().err


def _demo_store(path, seeds, disturbance=0.0, press=None, standoff=0.02):
    s = EpisodeStore(path, mode="w")
    for seed in seeds:
        w = s.create_episode({"shape": "square", "seed": seed, "command_disturbance_std": disturbance,
                              "strategy": {"standoff": standoff, "approach": "glide"},
                              **({"press_disturbance_std": press} if press else {})})
        for k in range(30):
            w.append("control", k / 60, q=np.full(2, seed + k / 100), action=np.zeros(2))
        w.close()
    return path


def test_merge_copies_complete_episodes_and_skips_ones_already_there(tmp_path, store, capsys):
    clean = _demo_store(tmp_path / "clean", [0, 1])
    dart = _demo_store(tmp_path / "dart", [500], disturbance=0.004)
    out = tmp_path / "all"
    assert main(["data", "merge", str(clean), str(dart), str(store), "--out", str(out)]) == 0
    merged = EpisodeStore(out, mode="r")
    # the hand-made store's incomplete episode stays behind; its complete one (no seed) comes along
    assert len(merged) == 4
    eps = [merged.read(n) for n in merged.episodes()]
    assert [e.attrs.get("seed") for e in eps] == [0, 1, 500, None]
    assert eps[2].attrs["copied_from"] == {"store": str(dart), "episode": "episode_000000"}
    source = EpisodeStore(dart, mode="r").read("episode_000000")
    np.testing.assert_array_equal(eps[2]["control"]["q"], source["control"]["q"])
    # again: the seeded episodes are there already
    assert main(["data", "merge", str(clean), str(dart), "--out", str(out)]) == 0
    assert len(EpisodeStore(out, mode="r")) == 4
    assert "3 already there" in capsys.readouterr().out
    # the same shape and seed under the chisel press is another demonstration
    pressed = _demo_store(tmp_path / "press", [0], press=0.003)
    assert main(["data", "merge", str(pressed), "--out", str(out)]) == 0
    assert len(EpisodeStore(out, mode="r")) == 5
    # and so is the same draw demonstrated with another strategy (another standoff); the same one is not
    capsys.readouterr()
    assert main(["data", "merge", str(_demo_store(tmp_path / "far", [0, 1], standoff=0.027)), str(clean),
                 "--out", str(out)]) == 0
    assert len(EpisodeStore(out, mode="r")) == 7 and "2 already there" in capsys.readouterr().out


def test_merge_refuses_a_missing_source_and_its_own_destination(tmp_path, capsys):
    clean = _demo_store(tmp_path / "clean", [0])
    assert main(["data", "merge", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")]) == 2
    assert main(["data", "merge", str(clean), "--out", str(clean)]) == 2
    assert "one of the sources" in capsys.readouterr().err
    assert len(EpisodeStore(clean, mode="r")) == 1
