"""``dpaftg view --recording STORE --save FILE.rrd``: a simulated episode in Rerun, read back with Rerun's own
reader (``rerun.chunk.RrdReader``): the arms from the project URDF at the measured joints, the chisel wrench
at the sensor frame, the four cameras, the native-rate series, the plan, the shield and the events."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun", reason="the 'rerun' extra is not installed")
pytest.importorskip("pybullet", reason="the 'sim' extra is not installed")

from rerun.chunk import RrdReader

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.recording import EpisodeStore

ROOT = Path(__file__).resolve().parents[1]
CELL = str(ROOT / "configs/cells/sim_pair.yaml")
ROBOTS = ("chisel_arm", "gripper_arm")
CAMERAS = ("global_left", "global_right", "chisel_wrist", "gripper_wrist")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Two simulated episodes of the expert: 2 s with all cameras, and one stopped by a tracking error."""
    from dpaftg_ctrl.cli.sim import SimSession

    path = tmp_path_factory.mktemp("rerun") / "demos.zarr"
    st = EpisodeStore(path, mode="a")
    for overrides, duration in (((), 2.0), (("safety.tracking_error_limit=0.01",), 1.0)):
        session = SimSession(CELL, "expert", "square", {"cameras": True}, overrides=overrides)
        try:
            session.run(0, duration, recorder=st.create_episode({"shape": "square", "seed": 0}))
        finally:
            session.close()
    return path


def _read(path: Path) -> dict[str, list]:
    """Entity path -> its chunks' record batches (Rerun's reader, no viewer)."""
    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def _column(batches: list, name: str) -> list:
    import pyarrow as pa

    def values(col):  # the time index is a duration: read it as integer nanoseconds
        return (col.cast(pa.int64()) if pa.types.is_duration(col.type) else col).to_pylist()

    return [v for b in batches if name in b.schema.names for v in values(b.column(name))]


def _rows(batches: list, name: str) -> int:
    return len(_column(batches, name))


def test_a_saved_recording_holds_the_cell_and_its_streams(store, tmp_path, capsys):
    rrd = tmp_path / "episode.rrd"
    st = EpisodeStore(store, mode="r")
    name = st.episodes()[0]
    assert main(["view", "--recording", str(store), "--episode", name, "--save", str(rrd), "--cell", CELL]) == 0
    assert str(rrd) in capsys.readouterr().out
    ep = st.read(name)
    ctrl = ep["control"]
    n = len(ctrl["t"])
    e = _read(rrd)

    # both arms from the project URDF (Rerun's URDF loader), placed at their base poses, posed at measured q
    for k, robot in enumerate(ROBOTS):
        links = [p for p in e if p.startswith(f"/world/{robot}/iiwa7/visual_geometries/")]
        assert len(links) >= 8, sorted(e)
        assert _column(e[f"/world/{robot}/base"], "Transform3D:child_frame") == [[f"{robot}/iiwa_link_0"]]
        for j in range(7):
            batches = e[f"/world/{robot}/joints/iiwa_joint_{j + 1}"]
            quats = np.array([row[0] for row in _column(batches, "Transform3D:quaternion")])
            assert len(quats) == n
            angle = 2 * np.arctan2(np.linalg.norm(quats[:, :3], axis=1), quats[:, 3])
            np.testing.assert_allclose(angle, np.abs(ctrl["q"][:, 7 * k + j]), atol=1e-5)
    assert "/tf_static" in e

    # the chisel wrench: an arrow pair in the sensor frame each tick; the series at the sensor's native rate
    arrows = e["/world/chisel_arm/wrench/chisel_ft"]
    assert _column(arrows, "CoordinateFrame:frame") == [["chisel_arm/ft_sensor"]]
    vectors = _column(arrows, "Arrows3D:vectors")
    assert len(vectors) == n
    np.testing.assert_allclose(np.array([v[0] for v in vectors]), ctrl["wrench"][:, :3] * 0.01, atol=1e-6)
    native = ep["wrench/chisel_ft"]
    assert len(native["t"]) > 10 * n  # 1020 Hz against 60 Hz
    fx = np.array([v[0] for v in _column(e["/plots/wrench/chisel_ft/fx"], "Scalars:scalars")])
    np.testing.assert_allclose(fx, native["force"][:, 0])
    np.testing.assert_allclose(_column(e["/plots/wrench/chisel_ft/fx"], "time"),
                               (native["t"] * 1e9).round().astype(np.int64), atol=1)

    # the four cameras, each frame the planner read
    for cam in CAMERAS:
        frames = ep[f"camera/{cam}"]
        assert _rows(e[f"/cameras/{cam}"], "Image:buffer") == len(frames["t"]) >= 5
        buf = _column(e[f"/cameras/{cam}"], "Image:buffer")[0][0]
        assert len(buf) == frames["color"][0].size

    # joint series at the control rate, plan, shield
    assert _rows(e["/plots/q/chisel_arm/iiwa_joint_4"], "Scalars:scalars") == n
    assert _rows(e["/planner/skill"], "Scalars:scalars") == len(ep["plan"]["t"]) >= 5
    ages = np.array([v[0] for v in _column(e["/planner/plan_age"], "Scalars:scalars")])
    assert len(ages) >= n - 12 and ages.min() >= 0 and ages.max() < 0.6  # within the cell's plan_timeout
    for robot in ROBOTS:
        change = np.array([v[0] for v in _column(e[f"/shield/change/{robot}"], "Scalars:scalars")])
        assert len(change) == n and change.min() >= 0
    assert _rows(e["/shield/active_rows"], "Scalars:scalars") == n
    texts = [t[0] for t in _column(e["/events"], "TextLog:text")]
    assert texts[0].startswith(f"episode {name}: cell sim_pair, policy expert") and "ran to its time limit" in texts[-1]


def test_safety_events_are_a_text_log(store, tmp_path):
    rrd = tmp_path / "stopped.rrd"
    st = EpisodeStore(store, mode="r")
    name = st.episodes()[1]
    events = st.read(name).attrs["events"]
    assert any(ev["kind"] == "tracking_error" for ev in events)
    assert main(["view", "--recording", str(store), "--episode", name, "--save", str(rrd)]) == 0
    log = _read(rrd)["/events"]
    texts = [t[0] for t in _column(log, "TextLog:text")]
    levels = [lv[0] for lv in _column(log, "TextLog:level")]
    stops = [i for i, t in enumerate(texts) if t.startswith("tracking_error safety_monitor:")]
    assert stops and all(levels[i] == "ERROR" for i in stops)
    assert "aborted: tracking_error" in texts[-1]


def test_without_rerun_the_view_says_which_extra(monkeypatch, store):
    import builtins

    real = builtins.__import__

    def no_rerun(name, globals=None, locals=None, fromlist=(), level=0):
        if name == "rerun" or name.startswith("rerun.") or "rerun_view" in (fromlist or ()):
            raise ImportError(f"No module named {name!r}")
        return real(name, globals, locals, fromlist, level)

    monkeypatch.setattr(builtins, "__import__", no_rerun)
    import sys

    monkeypatch.delitem(sys.modules, "dpaftg_ctrl.runtime.rerun_view", raising=False)
    with pytest.raises(SystemExit, match=r"rerun-sdk .*\.\[rerun\]"):
        main(["view", "--recording", str(store), "--save", str(store.parent / "never.rrd")])
    assert not (store.parent / "never.rrd").exists()
