"""LeRobot v3.0 datasets both ways: a recorded episode exported, read back with pyarrow and PyAV and through
`dpaftg import lerobot`, has the store's frame count and values (float32; images within the codec's error)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow", reason="the lerobot extra (pip install -e '.[lerobot]') is not installed")
av = pytest.importorskip("av", reason="the lerobot extra (pip install -e '.[lerobot]') is not installed")
pq = pytest.importorskip("pyarrow.parquet")

from dpaftg_ctrl.cli import main  # noqa: E402
from dpaftg_ctrl.interop.lerobot import CODEBASE_VERSION, read_frames, read_video  # noqa: E402
from dpaftg_ctrl.recording import EpisodeStore  # noqa: E402

ROBOTS = ["chisel_arm", "gripper_arm"]
CAMERAS = ["global_left", "global_right", "wrist_chisel", "wrist_gripper"]
H, W = 48, 64
# the codec's error on these pictures (h264, crf 18, yuv420p: chroma at half resolution), in 8-bit levels
MEAN_ERR, P99_ERR = 3.0, 12


def _assert_codec_close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    assert got.shape == want.shape, what
    err = np.abs(got.astype(int) - want.astype(int))
    assert err.mean() < MEAN_ERR and np.percentile(err, 99) <= P99_ERR, (what, err.mean(), err.max())


def _image(k: int, cam: int) -> np.ndarray:
    """A smooth picture (what cameras see; the codec's error is small on it) that changes with k."""
    y, x = np.mgrid[0:H, 0:W]
    img = np.stack([x * 3 + 5 * k, y * 4 + 10 * cam, np.full_like(x, 40 + 20 * k)], -1)  # no wrap-around
    return img.astype(np.uint8)


def _record(store: EpisodeStore, seed: int, seconds: float = 1.0) -> None:
    """An episode as the runtime records one: 60 Hz control, a 1 kHz F/T sensor with jitter, 5 Hz cameras."""
    rng = np.random.default_rng(seed)
    w = store.create_episode({"cell": "sim_pair", "policy": "expert", "seed": seed, "shape": "square",
                              "robot_order": ROBOTS, "dofs": [7, 7], "force_sensor_order": ["chisel_ft"],
                              "camera_order": CAMERAS, "gripper_order": ["gripper"], "control_hz": 60.0,
                              "planner_hz": 5.0, "phase_names": ["approach", "pry"]}, flush_rows=50)
    n = round(60 * seconds)
    native_t = np.arange(int(1000 * seconds)) / 1000 + rng.uniform(0, 2e-4, int(1000 * seconds))
    wv = rng.normal(size=(len(native_t), 6)) * [5, 5, 20, 0.3, 0.3, 0.1]
    j = 0
    for i in range(n):
        t = i / 60
        while j < len(native_t) and native_t[j] <= t + 1e-9:
            w.append("wrench/chisel_ft", float(native_t[j]), force=wv[j, :3], torque=wv[j, 3:])
            j += 1
        last = wv[max(j - 1, 0)]
        w.append("control", t, action=rng.normal(size=14), command=rng.normal(size=14) * 0.5,
                 gripper_cmd=np.array([0.08 - 0.001 * i]), q=rng.normal(size=14), qd=rng.normal(size=14),
                 wrench=last, phase=i // 30, skill=(i // 12) % 16)
        w.append("gripper/gripper", t, width=0.085 - 0.0005 * i, force=float(i % 7), grasped=i > 40)
        if i % 12 == 0:
            for c, cam in enumerate(CAMERAS):
                w.append(f"camera/{cam}", t + 0.004, color=_image(i // 12, c))
    w.add_event({"kind": "force_abort", "stamp": 0.5, "value": 31.0})
    w.close(complete=True, metrics={"success": False, "peak_force": 31.0})


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    store = EpisodeStore(root / "eps.zarr", mode="w")
    _record(store, 0)
    _record(store, 1, seconds=0.5)
    rc = main(["export", "lerobot", str(root / "eps.zarr"), "--out", str(root / "ds")])
    assert rc == 0
    return root


def test_info_json_has_every_field_the_loader_reads(exported):
    info = json.loads((exported / "ds/meta/info.json").read_text())
    assert info["codebase_version"] == CODEBASE_VERSION == "v3.0"
    assert info["fps"] == 60 and isinstance(info["fps"], int)
    assert info["total_episodes"] == 2 and info["total_frames"] == 90 and info["total_tasks"] == 1
    assert info["splits"] == {"train": "0:2"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    for key in ("chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "robot_type"):
        assert key in info
    feats = info["features"]
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index", "observation.state",
                "observation.wrench", "observation.wrench_native", "action"):
        assert {"dtype", "shape", "names"} <= set(feats[key]), key
    assert feats["observation.state"]["shape"] == [29]  # q, qd of 14 joints + gripper width
    assert feats["action"]["shape"] == [15]
    assert len(feats["observation.state"]["names"]) == 29
    for cam in CAMERAS:
        ft = feats[f"observation.images.{cam}"]
        assert ft["dtype"] == "video" and ft["shape"] == [H, W, 3] and ft["names"] == ["height", "width", "channels"]
        assert ft["info"]["video.fps"] == 60 and ft["info"]["video.codec"] == "h264"
    assert all("/" not in k for k in feats)
    stats = json.loads((exported / "ds/meta/stats.json").read_text())
    for key in ("observation.state", "action", "observation.wrench"):
        assert {"min", "max", "mean", "std", "count", "q01", "q99"} <= set(stats[key])
        assert len(stats[key]["mean"]) == feats[key]["shape"][0]
    assert np.array(stats[f"observation.images.{CAMERAS[0]}"]["mean"]).shape == (3, 1, 1)


def test_parquet_frames_match_the_store(exported):
    store = EpisodeStore(exported / "eps.zarr", mode="r")
    info, cols, eps = read_frames(exported / "ds")
    assert len(cols["index"]) == 90 and [e["length"] for e in eps] == [60, 30]
    table = pq.read_table(exported / "ds/data/chunk-000/file-000.parquet")
    assert pa.types.is_fixed_size_list(table.schema.field("observation.state").type)
    assert table.schema.field("observation.state").type.value_type == pa.float32()
    for ei, name in enumerate(store.episodes()):
        ep = store.read(name)
        ctrl = ep["control"]
        sel = cols["episode_index"] == ei
        n = len(ctrl["t"])
        assert sel.sum() == n == eps[ei]["dataset_to_index"] - eps[ei]["dataset_from_index"]
        width = ep["gripper/gripper"]["width"][:, None]
        state = np.concatenate([ctrl["q"], ctrl["qd"], width], 1)
        np.testing.assert_allclose(cols["observation.state"][sel], state.astype(np.float32))
        np.testing.assert_allclose(cols["action"][sel], np.concatenate([ctrl["command"], ctrl["gripper_cmd"]], 1)
                                   .astype(np.float32))
        np.testing.assert_allclose(cols["observation.wrench"][sel], ctrl["wrench"].astype(np.float32))
        np.testing.assert_allclose(cols["timestamp"][sel], (np.arange(n) / 60).astype(np.float32))
        # every native-rate sample is in exactly one tick
        ws = ep["wrench/chisel_ft"]
        count = cols["dpaftg.wrench_native_count"][sel].reshape(-1)
        assert count.sum() == len(ws["t"])
        k = info["features"]["dpaftg.wrench_native_t"]["shape"][0]
        native = cols["observation.wrench_native"][sel].reshape(n, k, 6)
        got = np.concatenate([native[i, : count[i]] for i in range(n)])
        np.testing.assert_allclose(got, np.concatenate([ws["force"], ws["torque"]], 1).astype(np.float32))


def test_videos_match_the_store_within_the_codec_error(exported):
    store = EpisodeStore(exported / "eps.zarr", mode="r")
    _, _, eps = read_frames(exported / "ds")
    for cam in CAMERAS:
        key = f"observation.images.{cam}"
        path = exported / f"ds/videos/{key}/chunk-000/file-000.mp4"
        ts, frames = read_video(path)
        assert len(frames) == 90
        np.testing.assert_allclose(ts, np.arange(90) / 60, atol=1e-6)  # LeRobot queries frames by timestamp
        for ei, name in enumerate(store.episodes()):
            ep = store.read(name)
            row = eps[ei]
            _, mine = read_video(path, row[f"videos/{key}/from_timestamp"], row[f"videos/{key}/to_timestamp"])
            cs = ep[f"camera/{cam}"]
            idx = np.clip(np.searchsorted(cs["t"], ep["control"]["t"] + 1e-9, side="right") - 1, 0, None)
            expected = cs["color"][idx]
            _assert_codec_close(mine, expected, cam)


def test_import_restores_the_streams(exported):
    rc = main(["import", "lerobot", str(exported / "ds"), "--out", str(exported / "back.zarr")])
    assert rc == 0
    src = EpisodeStore(exported / "eps.zarr", mode="r")
    back = EpisodeStore(exported / "back.zarr", mode="r")
    assert len(back) == len(src) == 2
    for a_name, b_name in zip(src.episodes(), back.episodes(), strict=True):
        a, b = src.read(a_name), back.read(b_name)
        assert set(b.streams) == set(a.streams)
        for stream in a.streams:
            sa, sb = a[stream], b[stream]
            assert set(sb) == set(sa), stream
            assert len(sb["t"]) == len(sa["t"]), stream
            np.testing.assert_allclose(sb["t"], sa["t"], err_msg=stream)
            for f in sa:
                if f == "color":
                    _assert_codec_close(sb[f], sa[f], stream)
                elif sa[f].dtype.kind == "f":
                    np.testing.assert_allclose(sb[f], sa[f].astype(np.float32), rtol=1e-6, atol=1e-7,
                                               err_msg=f"{stream}/{f}")
                else:
                    np.testing.assert_array_equal(sb[f], sa[f], err_msg=f"{stream}/{f}")
        for key in ("robot_order", "dofs", "control_hz", "camera_order", "metrics", "seed", "shape"):
            assert b.attrs[key] == a.attrs[key], key
        assert b.attrs["events"] == a.attrs["events"]


def test_tasks_parquet_reads_as_pandas_writes_it(exported):
    table = pq.read_table(exported / "ds/meta/tasks.parquet")
    assert table.column("task_index").to_pylist() == [0]
    meta = json.loads(table.schema.metadata[b"pandas"])
    assert meta["index_columns"] == ["task"]
    pd = pytest.importorskip("pandas")
    tasks = pd.read_parquet(exported / "ds/meta/tasks.parquet")
    assert tasks.index.name == "task" and int(tasks.iloc[0].task_index) == 0


def test_recorded_runtime_episode_round_trips(tmp_path):
    """An episode recorded by the LockstepRunner (the in-memory test cell: two arms, F/T, camera, gripper)."""
    from test_runtime_support import ClipFilter, ForceMonitor, SinePolicy, make_cell

    from dpaftg_ctrl.clock import SimClock
    from dpaftg_ctrl.runtime.lockstep import LockstepRunner

    store = EpisodeStore(tmp_path / "rt.zarr", mode="w")
    cell = make_cell(clock=SimClock())
    runner = LockstepRunner(cell, SinePolicy(cameras=("wrist",)), safety_filter=ClipFilter(),
                            monitor=ForceMonitor(), planner_latency=0.05, recorder=store.create_episode({}))
    with cell:
        runner.run_episode(0.5, seed=3)
    assert main(["export", "lerobot", str(tmp_path / "rt.zarr"), "--out", str(tmp_path / "ds")]) == 0
    assert main(["import", "lerobot", str(tmp_path / "ds"), "--out", str(tmp_path / "back.zarr")]) == 0
    a = EpisodeStore(tmp_path / "rt.zarr", mode="r").read("episode_000000")
    b = EpisodeStore(tmp_path / "back.zarr", mode="r").read("episode_000000")
    assert set(b.streams) >= {"control", "camera/wrist"}
    np.testing.assert_allclose(b["control"]["q"], a["control"]["q"].astype(np.float32))
    assert len(b["camera/wrist"]["t"]) == len(a["camera/wrist"]["t"])
    np.testing.assert_allclose(b["camera/wrist"]["t"], a["camera/wrist"]["t"])


def test_export_refuses_a_non_empty_directory(exported, capsys):
    rc = main(["export", "lerobot", str(exported / "eps.zarr"), "--out", str(exported / "ds")])
    assert rc == 2 and "not empty" in capsys.readouterr().err


def test_import_refuses_other_versions(tmp_path, capsys):
    (tmp_path / "ds/meta").mkdir(parents=True)
    (tmp_path / "ds/meta/info.json").write_text(json.dumps({"codebase_version": "v2.1", "features": {}}))
    rc = main(["import", "lerobot", str(tmp_path / "ds"), "--out", str(tmp_path / "s.zarr")])
    assert rc == 2 and "v2.1" in capsys.readouterr().err
